"""The estimation phase of the strategies that count by events (beyond the paper): ``echo``
(an echo of motion, the paper's sensing and messages only) and ``token`` (a hop-count token,
one integer per message), for a whole ring or a batch of rings at once.

Every robot runs the robot program (``robot.program``) over one ``State`` of shape
``(B, n)`` on an ideal network (every message arrives at the instant it is sent), as the
per-robot swarm (``robot.agent.RobotRing``) does one robot at a time; the phase ends at the first
instant at which every vertex robot has declared its count, and that instant is the
formation's first (the robots' state is taken before they act on it), as in the phase engine.

``engine.run_estimation`` runs it for these strategies and wraps what it returns in an
``EstimationPhase``.

Examples
--------
>>> from polyformation.model.ring import Ring
>>> from polyformation.sim.engine import run_estimation
>>> ring = Ring(12, (0, 5, 7))
>>> q0 = np.random.default_rng(1).uniform(-1, 1, (12, 2))
>>> est = run_estimation(ring, q0, strategy="echo", dt=0.01)
>>> est.estimate.tolist(), est.stopped_step.tolist()
([5, 2, 5], [35, 17, 35])
"""

from __future__ import annotations

import math

import numpy as np

from .. import defaults
from ..model import laws
from ..model.estimators import EVENT_STRATEGIES, strategy_sigma
from ..model.ring import Ring
from ..robot import program as prog
from ..robot.compiled import RobotRows

__all__ = ["count_by_events"]


def _params(strategy: str, alpha: float, dt: float, excitation, max_steps: int) -> prog.Params:
    return prog.Params.make(delta_e=alpha * dt, dt=dt, strategy=strategy, excitation=excitation,
                            silence=0, until_told=True, est_cap=max_steps)


def _state(ring: Ring, B: int, p: prog.Params) -> prog.State:
    st = prog.State.blank((B, ring.n))
    st.vu[:] = st.vd[:] = 1
    st.is_vertex[:] = ring.is_vertex[None]
    st.is_anchor[:, ring.anchor] = True
    prog.restart(st, st.is_vertex, "start", 0, p)
    return st


def _inbox(box: prog.Outbox, pred, succ) -> prog.Inbox:
    """What every robot hears at once on the ideal network."""
    ok = np.ones(box.ver_succ.shape, dtype=bool)
    return prog.Inbox(ok, ok.copy(), box.v_succ[:, pred], box.v_pred[:, succ],
                      box.ver_succ[:, pred], box.ver_pred[:, succ], 0,
                      tok_p=box.tok_succ[:, pred])


class _Program:
    """Every robot through the NumPy program at once (one ``State`` of shape ``(B, n)``)."""

    def __init__(self, st: prog.State, p: prog.Params, n: int) -> None:
        self.st, self.p = st, p
        self.pred, self.succ = (np.arange(n) - 1) % n, (np.arange(n) + 1) % n

    def get(self, name: str) -> np.ndarray:
        return getattr(self.st, name)

    def sense(self, k: int) -> None:
        st = self.st
        box = prog.outbox(st, self.p)
        self.here = prog.estimating(st)
        prog.sense(st, k, _inbox(box, self.pred, self.succ),
                   np.ones(st.vu.shape, dtype=bool), self.p)

    def act(self, Q) -> None:
        prog.act(self.st, Q, Q[:, self.pred], Q[:, self.succ], self.p, self.here)


def count_by_events(ring: Ring, q: np.ndarray, rec, *, strategy: str, alpha: float = 0.5,
                    dt: float = defaults.ESTIMATION_DT,
                    max_steps: int = defaults.ESTIMATION_MAX_STEPS,
                    excitation=defaults.EXCITATION, continue_for: float = 0.0,
                    history: bool = True, truth=None, progress=None,
                    compiled: bool = False) -> dict:
    """Run the estimation phase with an event strategy from the checked start ``q``
    ``(..., n, 2)``, recording into ``rec`` (``engine``'s recorder). Returns the fields of
    ``engine.EstimationPhase``: its ``ratio`` holds what the vertex robots read (the
    predecessor's displacement along the excitation in pulses for ``echo``, the token heard for
    ``token``) and ``value`` the count once declared (NaN before). ``alpha`` plays no part in
    the counting; it is kept for the record. ``compiled``: every robot through the compiled
    robot (``robot.compiled.RobotRows``, bit-equal to the NumPy program; needs numba). The
    other arguments are ``engine.run_estimation``'s.

    Examples
    --------
    >>> from polyformation.sim.phase_common import _Recorder
    >>> ring = Ring(7, (0, 2, 5))
    >>> out = count_by_events(ring, np.zeros((7, 2)), _Recorder(None, 1.0), strategy="token")
    >>> out["estimate"].tolist(), out["steps"]
    ([2, 3, 2], 3)
    """
    if strategy not in EVENT_STRATEGIES:
        raise ValueError(f"{strategy!r} is not an event strategy ({', '.join(EVENT_STRATEGIES)})")
    batch = q.shape[:-2]
    B = int(np.prod(batch, dtype=np.int64)) if batch else 1
    Q = q.reshape(B, ring.n, 2)
    p = _params(strategy, alpha, dt, excitation, max_steps)
    st = _state(ring, B, p)
    robots = RobotRows(st, p) if compiled else _Program(st, p, ring.n)
    books = _Books(ring, Q, p, truth, history)
    horizon, v_old, end, end_state, k = max_steps, np.zeros_like(Q), None, None, 0
    while True:
        v = robots.get("V").copy()  # what every robot sends, and flies over this interval
        robots.sense(k)
        counted = books.instant(k, robots, Q)
        rec.add(k, Q.reshape(q.shape), v.reshape(q.shape))
        if end is None and (counted.all() or k >= max_steps):
            end = k
            horizon = min(max_steps, k + int(math.ceil(continue_for * k)))
            end_state = (Q.copy(), v.copy(), v_old.copy())
        if end is not None and k >= horizon:
            break
        robots.act(Q)
        v_old = v
        Q = laws.move(Q, v, dt)
        k += 1
        if progress is not None:
            progress(1)
    shape = batch + (ring.m,)
    q_end, v_end, vo_end = (a.reshape(q.shape) for a in end_state)
    rec.add(end, q_end, v_end, force=True)
    rec.add(k, Q.reshape(q.shape), robots.get("V").reshape(q.shape), force=True)
    steps, pos, vel = rec.arrays(q.shape)
    return dict(strategy=strategy, alpha=float(alpha), dt=float(dt),
                sigma=strategy_sigma(strategy), steps=int(end), horizon=int(k),
                q=q_end, v=v_end, v_old=vo_end, record_steps=steps, positions=pos,
                velocities=vel, **books.fields(robots, k, shape))


class _Books:
    """What the counting vertex robots read and declared, instant by instant."""

    def __init__(self, ring: Ring, Q, p: prog.Params, truth, history: bool) -> None:
        B, m = Q.shape[0], ring.m
        self.est = np.roll(np.asarray(ring.vertices), -1)  # chain i is counted by s_{i+1}
        self.p, self.history = p, history
        self.e = p.exc / (p.exc_norm * p.pulse)
        self.q0_pred = Q[:, self.est - 1].copy()
        self.truth = None if truth is None else np.broadcast_to(np.asarray(truth), (B, m))
        self.last_wrong = np.full((B, m), -1, dtype=np.int64)
        self.stopped = np.full((B, m), -1, dtype=np.int64)
        self.signals: list = []
        self.values: list = []

    def instant(self, k: int, robots, Q) -> np.ndarray:
        """Take instant ``k``'s reading and counts; returns which chains are counted."""
        est = self.est
        count = robots.get("count")
        counted = count[:, est] > 0
        self.stopped = np.where(counted & (self.stopped < 0), k, self.stopped)
        value = np.where(counted, count[:, est], np.nan).astype(float)
        signal = (robots.get("tok_p")[:, est].astype(float) if self.p.token
                  else (Q[:, est - 1] - self.q0_pred) @ self.e)
        if self.truth is not None:
            wrong = np.nan_to_num(value, nan=-1.0) != self.truth
            self.last_wrong = np.where(wrong, k, self.last_wrong)
        _keep(self.signals, self.values, signal, value, self.history)
        return counted

    def fields(self, robots, k: int, shape) -> dict:
        stopped, lw = self.stopped, self.last_wrong
        estimate = np.where(stopped >= 0, robots.get("count")[:, self.est], -1)
        return dict(ratio=np.stack(self.signals).reshape((-1,) + shape),
                    value=np.stack(self.values).reshape((-1,) + shape),
                    estimate=estimate.reshape(shape), stopped_step=stopped.reshape(shape),
                    complete=bool((stopped >= 0).all()),
                    settled=None if self.truth is None else
                    np.where(lw + 1 > k, -1, lw + 1).reshape(shape))


def _keep(signals: list, values: list, signal, value, history: bool) -> None:
    if history:
        signals.append(signal)
        values.append(value)
    else:
        signals[:] = [signal]
        values[:] = [value]
