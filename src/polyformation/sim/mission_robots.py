"""The mission's network and the three ways its robots are stepped: ``_Network`` (delay,
loss and noise between ring neighbours), ``_Together`` (every robot of the batch at once, one
``State``), ``_OneByOne`` (each robot on its own memory: what a robot computes depends on its
memory and inbox alone) and ``_Fused`` (the compiled kernel, ``sim.fused_mission``). All run
``robot.program`` with the same ``Params`` (``_params``, from the mission's phases);
``sim.mission`` is the world around them.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..model.perturb import Perturbations
from ..robot import program as prog
from ..robot.safety import guard
from ..robot.program import Inbox, Outbox, Params, State

#: ``backend="auto"`` picks the compiled kernel for batches of at least this many robots, or
#: when robots times formation steps reach ``AUTO_FUSED_WORK``.
AUTO_FUSED_ROBOTS = 1000
AUTO_FUSED_WORK = 2_000_000
BACKENDS = ("auto", "numpy", "fused")


class _Network:
    """The world's network between ring neighbours: a message sent at ``k`` arrives at
    ``k + delay`` unless lost (each message independently), with noise on the velocity it
    carries; a crashed robot's messages never arrive."""

    def __init__(self, B, cap, p: Perturbations, rng):
        self.d, self.D = p.delay, p.delay + 1
        self.loss, self.noise, self.rng = p.loss, p.noise_velocity, rng
        self.hs_v = np.zeros((self.D, B, cap, 2))   # towards the successor
        self.hp_v = np.zeros((self.D, B, cap, 2))   # towards the predecessor
        self.hs_ver = np.zeros((self.D, B, cap), dtype=np.int64)
        self.hp_ver = np.zeros((self.D, B, cap), dtype=np.int64)
        self.hs_tok = np.zeros((self.D, B, cap), dtype=np.int64)
        self.h_ok = np.zeros((self.D, cap), dtype=bool)

    def send(self, k: int, box: Outbox, ok) -> None:
        s = k % self.D
        self.hs_v[s], self.hp_v[s] = box.v_succ, box.v_pred
        self.hs_ver[s], self.hp_ver[s] = box.ver_succ, box.ver_pred
        self.hs_tok[s] = box.tok_succ
        self.h_ok[s] = ok

    def deliver(self, k: int, pred, succ, alive) -> Inbox | None:
        """What each robot receives at instant ``k`` from its predecessor and successor."""
        if k < self.d:
            return None
        s = (k - self.d) % self.D
        B = self.hs_v.shape[1]
        ok_p = np.broadcast_to(self.h_ok[s][pred] & alive, (B, alive.size))
        ok_s = np.broadcast_to(self.h_ok[s][succ] & alive, (B, alive.size))
        if self.loss:
            ok_p = ok_p & (self.rng.random(ok_p.shape) >= self.loss)
            ok_s = ok_s & (self.rng.random(ok_s.shape) >= self.loss)
        vp, vs = self.hs_v[s][:, pred], self.hp_v[s][:, succ]
        if self.noise:
            vp = vp + self.rng.normal(0.0, self.noise, vp.shape)
            vs = vs + self.rng.normal(0.0, self.noise, vs.shape)
        return Inbox(ok_p, ok_s, vp, vs, self.hs_ver[s][:, pred], self.hp_ver[s][:, succ],
                     self.d, tok_p=self.hs_tok[s][:, pred])


class _Together:
    """All robots of the batch stepped at once: one ``State`` of shape ``(B, capacity)``."""

    def __init__(self, st: State, p: Params) -> None:
        self.st, self.p = st, p
        self.est_here = None

    def get(self, name: str) -> np.ndarray:
        return getattr(self.st, name)

    def set(self, name: str, robots, value) -> None:
        getattr(self.st, name)[:, robots] = value

    def outbox(self) -> Outbox:
        self.est_here = prog.estimating(self.st)
        return prog.outbox(self.st, self.p)

    def sense(self, k, inbox, listening):
        return prog.sense(self.st, k, inbox, listening, self.p)

    def act(self, Q, qp, qs, hold):
        return prog.act(self.st, Q, qp, qs, self.p, self.est_here, hold=hold)

    def guard(self, Q, rel, count, hold):
        guard(self.st, Q, rel, count, self.p, hold)

    def apply(self, fn, *masks, **kw):
        return fn(self.st, *masks, **kw)


class _Fused(_Together):
    """All robots of the batch in the compiled kernel (``sim.fused_mission``), many instants per
    call; events, silences and records are handled here between calls, on the same ``State``."""


def _slice(x, i):
    return x if np.ndim(x) == 0 else x[:, i]


class _OneByOne(_Together):
    """Each robot stepped on its own memory (a ``State`` of shape ``(B,)`` per robot), one
    robot after the other: what a robot computes depends on its memory and its inbox alone."""

    def __init__(self, st: State, p: Params) -> None:
        self.p = p
        self.robots = [st.take((slice(None), i)) for i in range(st.vu.shape[1])]
        self.est_here = None

    def get(self, name: str) -> np.ndarray:
        return np.stack([getattr(r, name) for r in self.robots], axis=1)

    def set(self, name: str, robots, value) -> None:
        ids = range(len(self.robots))[robots] if isinstance(robots, slice) else robots
        for i in np.atleast_1d(ids):
            getattr(self.robots[int(i)], name)[:] = value

    def outbox(self) -> Outbox:
        self.est_here = np.stack([prog.estimating(r) for r in self.robots], axis=1)
        boxes = [prog.outbox(r, self.p) for r in self.robots]
        return Outbox(*(np.stack([getattr(b, f) for b in boxes], axis=1)
                        for f in Outbox.FIELDS))

    def sense(self, k, inbox, listening):
        outs = []
        for i, r in enumerate(self.robots):
            box = None if inbox is None else Inbox(
                inbox.ok_p[:, i], inbox.ok_s[:, i], inbox.v_p[:, i], inbox.v_s[:, i],
                inbox.ver_p[:, i], inbox.ver_s[:, i], inbox.age, tok_p=inbox.tok_p[:, i])
            outs.append(prog.sense(r, k, box, listening[:, i], self.p))
        return (np.stack([o[0] for o in outs], axis=1), np.stack([o[1] for o in outs], axis=1))

    def act(self, Q, qp, qs, hold):
        return np.stack([prog.act(r, Q[:, i], qp[:, i], qs[:, i], self.p, self.est_here[:, i],
                                  hold=hold[:, i]) for i, r in enumerate(self.robots)], axis=1)

    def guard(self, Q, rel, count, hold):
        for i, r in enumerate(self.robots):
            guard(r, Q[:, i], rel[:, i], count[:, i], self.p, hold[:, i])

    def apply(self, fn, *masks, **kw):
        outs = [fn(r, *(_slice(m, i) for m in masks), **kw) for i, r in enumerate(self.robots)]
        if outs[0] is None:
            return None
        if isinstance(outs[0], tuple):
            return tuple(np.stack(part, axis=1) for part in zip(*outs))
        return np.stack(outs, axis=1)


def _params(estimation, formation, p: Perturbations, excitation, rule, safety=None) -> Params:
    """Every robot's ``Params`` from a mission's phases and perturbations."""
    dt = float(formation.dt if formation is not None else estimation.dt)
    return Params.make(
        delta_e=estimation.alpha * estimation.dt, dt=dt, dt_e=estimation.dt,
        strategy=estimation.strategy,
        alpha_f=float(formation.alpha) if formation is not None else 0.0,
        sigma_f=int(formation.sigma) if formation is not None else 1, excitation=excitation,
        rule=rule, smoothing=int(getattr(estimation, "smoothing", 1)),
        est_cap=int(estimation.max_steps),
        stale_messages=getattr(estimation, "stale_messages", "reuse"),
        lossy=p.loss > 0 or p.delay > 0, max_speed=p.max_speed, silence=p.silence_timeout,
        law_f=getattr(formation, "law", "paper"),
        beta_f=float(getattr(formation, "beta", None) or 0.0), safety=safety)


def _backend(backend: str, robots: int, steps: int = 0, params: Params | None = None) -> str:
    """The backend that runs a mission: ``auto`` resolved, the compiled kernel's needs and
    the safety filter's backends checked."""
    from . import fused

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    # the compiled kernel runs every registered formation law and every counting strategy
    if backend == "fused" and not fused.available():
        raise InputError("the fused mission backend needs numba: pip install "
                         "'polyformation[compiled]'")
    if backend == "auto":
        big = robots >= AUTO_FUSED_ROBOTS or robots * steps >= AUTO_FUSED_WORK
        return "fused" if fused.available() and big else "numpy"
    return backend
