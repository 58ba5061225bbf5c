"""The vectorized ring engine: the estimation phase on all chains at once, then the formation.

State arrays have shape ``(..., n, 2)``: any leading axes are a batch of independent rings with
the same topology. Every robot is moved by the functions of ``laws`` and nothing else.

Timing convention: ``step k`` takes the ring from instant ``k`` to ``k + 1``. At instant ``k``
every robot broadcasts its position and velocity (a vertex robot that estimates reports its
virtual velocity to its predecessor instead); with sigma = 1 the laws use the velocities of
instant ``k``, with sigma = 2 those of instant ``k - 1``. Velocities start at zero and nothing was
sent before instant 0.

Examples
--------
>>> import numpy as np
>>> from polyformation.model.ring import Ring
>>> ring = Ring(7, (0, 2, 5))
>>> q0 = np.random.default_rng(0).uniform(-1, 1, (7, 2))
>>> est = run_estimation(ring, q0, strategy="latest", alpha=0.1, dt=1.0)
>>> est.estimate.tolist()
[2, 3, 2]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import defaults
from ..errors import InputError
from ..model import laws
from ..model.estimators import (EVENT_STRATEGIES, STRATEGIES, StopRule, estimate_count, stop_update,
                                strategy_sigma)
from ..model.formation_laws import FORMATION_LAWS
from ..model.ring import Ring, l_star, vertex_offsets

__all__ = ["EstimationPhase", "FormationPhase", "run_estimation", "run_formation", "l_star",
           "vertex_offsets", "first_ok_for_good", "law_gains", "law_text"]

Progress = Callable[[int], None]


class _Recorder:
    """Keeps every ``every``-th state (and always the last one)."""

    def __init__(self, every: int | None, dt: float, t0: float = 0.0) -> None:
        self.every = every
        self.dt = dt
        self.t0 = t0
        self.steps: list[int] = []
        self.q: list[np.ndarray] = []
        self.v: list[np.ndarray] = []

    def add(self, k: int, q: np.ndarray, v: np.ndarray, force: bool = False) -> None:
        if self.every is None:
            return
        if force or k % self.every == 0:
            if self.steps and self.steps[-1] == k:
                return
            self.steps.append(k)
            self.q.append(q.copy())
            self.v.append(v.copy())

    def arrays(self, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.steps:
            empty = np.zeros((0,) + tuple(shape))
            return np.zeros(0, dtype=np.int64), empty, empty.copy()
        return np.asarray(self.steps), np.stack(self.q), np.stack(self.v)


def first_ok_for_good(ok: np.ndarray) -> np.ndarray:
    """First index along axis 0 from which ``ok`` holds to the end; ``-1`` where it never does
    (including when the last entry is not ok).

    Examples
    --------
    >>> first_ok_for_good(np.array([True, False, True, True])).item()
    2
    >>> first_ok_for_good(np.array([True, False])).item()
    -1
    """
    ok = np.asarray(ok, dtype=bool)
    idx = np.arange(ok.shape[0]).reshape((-1,) + (1,) * (ok.ndim - 1))
    start = np.where(~ok, idx, -1).max(axis=0) + 1
    return np.where(start >= ok.shape[0], -1, start)


@dataclass
class EstimationPhase:
    """What the estimation phase produced.

    Attributes
    ----------
    strategy, alpha, dt, sigma : the phase's parameters.
    steps : int
        Instant at which the last vertex robot declared its estimate final (the phase's end),
        or ``max_steps`` if some did not.
    horizon : int
        Number of steps actually simulated (``>= steps`` when the run went on to check).
    ratio, value : arrays ``(horizon + 1, ..., m)``
        Measured ``|v_{n'}|/|v_n|`` and the real-valued count estimate, per chain and instant
        (only the last instant, shape ``(1, ..., m)``, when run without history).
    estimate : int array ``(..., m)``
        Final integer estimate of each chain (the rounded last value where the rule never stopped).
    stopped_step : int array ``(..., m)``
        Instant at which the rule declared the estimate final, ``-1`` if it never did.
    q, v, v_old : final state at instant ``steps`` (for the formation phase).
    settled : int array ``(..., m)`` or None
        With ``truth`` given: first instant from which the rounded estimate equals the truth to
        the end of the horizon (``-1`` if never).
    record_steps, positions, velocities : recorded trajectory.
    """

    strategy: str
    alpha: float
    dt: float
    sigma: int
    steps: int
    horizon: int
    ratio: np.ndarray
    value: np.ndarray
    estimate: np.ndarray
    stopped_step: np.ndarray
    q: np.ndarray
    v: np.ndarray
    v_old: np.ndarray
    record_steps: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    complete: bool = field(default=True)
    settled: np.ndarray | None = None
    #: The executor that ran the phase: ``numpy``, ``fused`` or ``program`` (the robot
    #: program over the whole ring, for the strategies that count by events).
    engine: str = "numpy"

    @property
    def delta(self) -> float:
        return self.alpha * self.dt

    def settled_step(self, truth) -> np.ndarray:
        """First instant after which the rounded estimate equals ``truth`` for the rest of the
        simulated horizon (``-1`` if it never does); for evaluation only."""
        ok = np.rint(np.nan_to_num(self.value, nan=-1.0)) == np.asarray(truth)
        return first_ok_for_good(ok)


def _padded(x: np.ndarray) -> np.ndarray:
    """Copy ``(..., n, 2)`` into ``(..., n + 2, 2)`` with wrap-around rows: row 0 mirrors robot
    ``n - 1`` and row ``n + 1`` mirrors robot 0, so every robot's predecessor and successor are
    plain slices ``[..., :-2, :]`` and ``[..., 2:, :]`` (views, no gathering)."""
    out = np.empty(x.shape[:-2] + (x.shape[-2] + 2, x.shape[-1]))
    out[..., 1:-1, :] = x
    _wrap(out)
    return out


def _wrap(p: np.ndarray) -> None:
    p[..., 0, :] = p[..., -2, :]
    p[..., -1, :] = p[..., 1, :]


def _check_q0(ring: Ring, q0, copy: bool = True) -> np.ndarray:
    q0 = np.array(q0, dtype=float) if copy else np.asarray(q0, dtype=float)
    if q0.ndim < 2 or q0.shape[-2:] != (ring.n, 2):
        raise ValueError(f"initial positions must have shape (..., {ring.n}, 2), got {q0.shape}")
    if not np.all(np.isfinite(q0)):
        raise ValueError("initial positions must be finite")
    return q0


ENGINES = ("auto", "numpy", "fused")
#: Most steps per kernel call (fewer when the per-step outputs of a large batch would outgrow
#: the state: see ``_chunk``).
CHUNK = 256


def _chunk(batch_size: int, m: int, n: int, per_step: int) -> int:
    """Steps per kernel call such that what a call keeps per step (the stepper's
    ``per_step`` numbers per chain and run) stays within two thirds of the state's size
    (positions, velocities, previous velocities), or 64 Ki numbers for small rings."""
    room = max(4 * n * batch_size, 65536)
    return int(max(1, min(CHUNK, room // max(1, per_step * m * batch_size))))


#: Most steps per kernel call when the stopping rule runs in the kernel.
RULED_CHUNK = 1024


#: ``auto`` takes the fused engine from this many robots (ring size times batch) on; below
#: it, loading the compiled kernels costs more than they save.
AUTO_FUSED_ROBOTS = 4096


def _engine(engine: str, robots: int = AUTO_FUSED_ROBOTS) -> str:
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    from . import fused

    if engine == "auto":
        return "fused" if fused.available() and robots >= AUTO_FUSED_ROBOTS else "numpy"
    if engine == "fused" and not fused.available():
        raise InputError("the fused engine needs numba: pip install 'polyformation[compiled]'")
    return engine


class _NumpyEstimation:
    """The reference stepper: whole-ring NumPy expressions, one step at a time."""

    per_step = 1  # numbers kept per chain, run and step: the ratio

    def __init__(self, ring, q, excitation, alpha, dt, sigma):
        self.batch = q.shape[:-2]
        self.alpha, self.dt, self.sigma = alpha, dt, sigma
        # chain i is estimated by s_{i+1}: arrays over chains use these robots
        self.est_idx = np.roll(np.asarray(ring.vertices), -1)
        self.pred_idx = (self.est_idx - 1) % ring.n
        self.vidx = np.asarray(ring.vertices)
        # padded state: Q positions, V velocities (= what each robot reports to its successor);
        # OV, OTP what each robot reported to its successor and predecessor one instant
        # earlier (a vertex robot reports its virtual velocity to its predecessor)
        self.Q = _padded(q)
        self.V = np.zeros_like(self.Q)
        self.OV = np.zeros_like(self.Q)
        self.OTP = np.zeros_like(self.Q)
        self.virt = np.broadcast_to(np.asarray(excitation, dtype=float),
                                    self.batch + (ring.m, 2)).copy()

    def ruled_until(self, books) -> int:
        """The stopping rule never runs in a NumPy step (see ``_FusedEstimation``)."""
        return 0

    def measure(self) -> np.ndarray:
        # a vertex robot's own velocity is zero: towards its successor it is a still neighbour
        return laws.velocity_ratio(self.V[..., self.pred_idx + 1, :], self.virt)

    def step(self, steps: int) -> np.ndarray:
        out = np.empty((steps,) + self.batch + (self.est_idx.size,))
        for j in range(steps):
            Q, V = self.Q, self.V
            TP = V.copy()
            TP[..., self.est_idx + 1, :] = self.virt
            _wrap(TP)
            src_prev, src_next = (V, TP) if self.sigma == 1 else (self.OV, self.OTP)
            qc = Q[..., 1:-1, :]
            mid = laws.midpoint_law(qc, Q[..., :-2, :], Q[..., 2:, :], src_prev[..., :-2, :],
                                    src_next[..., 2:, :], self.alpha)
            mid[..., self.vidx, :] = laws.hold_law(qc[..., self.vidx, :])
            Q[..., 1:-1, :] = laws.move(qc, V[..., 1:-1, :], self.dt)
            _wrap(Q)
            self.OV, self.OTP = V, TP
            self.V = _padded(mid)
            self.virt = laws.excitation_law(self.virt)
            out[j] = self.measure()
        return out

    def state(self):
        """Unpadded copies of positions, velocities and the previous velocities."""
        return (self.Q[..., 1:-1, :].copy(), self.V[..., 1:-1, :].copy(),
                self.OV[..., 1:-1, :].copy())


class _FusedEstimation:
    """The numba stepper (``fused``): the ring stepped in place, blocked in time."""

    def __init__(self, ring, q, excitation, alpha, dt, sigma):
        from . import fused

        self.fused = fused
        self.batch = q.shape[:-2]
        n, m = ring.n, ring.m
        B = int(np.prod(self.batch, dtype=np.int64)) if self.batch else 1
        vidx = np.roll(np.asarray(ring.vertices), -1).astype(np.int64)  # estimator of chain j
        pred = (vidx - 1) % n
        self.consts = {"vidx": vidx, "pred_idx": pred.astype(np.int64),
                       "pred_pred": ((pred - 1) % n).astype(np.int64),
                       "alpha": float(alpha), "dt": float(dt), "sigma": int(sigma)}
        z = np.zeros((B, 2, n))
        virt = np.broadcast_to(np.asarray(excitation, dtype=float), (B, m, 2))
        self.st = {"q": fused.to_soa(q.reshape(B, n, 2).astype(float)), "v": z.copy(),
                   "vo": z.copy(), "virt": fused.to_soa(virt), "old_virt": np.zeros((B, 2, m))}
        self.n, self.m = n, m
        # numbers kept per chain, run and step: the ratio and its estimate, and the records
        # of long rings
        self.per_step = 2 + (4 if fused.records_needed(n) else 0)

    def measure(self) -> np.ndarray:
        st, c = self.st, self.consts
        f = self.fused.from_soa
        r = laws.velocity_ratio(f(st["v"][..., c["pred_idx"]]), f(st["virt"]))
        return r.reshape(self.batch + (self.m,))

    def release(self):
        """The final state, releasing the kernel's arrays one by one (keeps the peak memory
        low)."""
        shape = self.batch + (self.n, 2)
        f = self.fused.from_soa
        return tuple(f(self.st.pop(k)).reshape(shape) for k in ("q", "v", "vo"))

    def step(self, steps: int) -> np.ndarray:
        r = self.fused.estimation_steps(self.st, self.consts, steps)
        return r.reshape((steps,) + self.batch + (self.m,))

    def ruled_until(self, books) -> int:
        """Up to which instant ``step_ruled`` can run this phase (0: not at all): small rings,
        no history, the compiled rule, and as far as its window table reaches."""
        if books.compiled and not books.history and not self.fused.records_needed(self.n):
            from .fused_rule import RULED_TABLE_MAX

            return 4 * RULED_TABLE_MAX
        return 0

    def step_ruled(self, k: int, steps: int, books) -> bool:
        """``steps`` steps from instant ``k`` with the stopping rule in the kernel
        (``fused_rule.ruled_estimation_steps``); True when the phase ended at the last."""
        from .fused_rule import ruled_estimation_steps

        return ruled_estimation_steps(self.st, self.consts, k, steps, books)

    def state(self):
        shape = self.batch + (self.n, 2)
        f = self.fused.from_soa
        return (f(self.st["q"]).reshape(shape), f(self.st["v"]).reshape(shape),
                f(self.st["vo"]).reshape(shape))


def _earliest_end(rule, nhat, run, done, delta, sigma) -> int:
    """Lower bound on the steps until every estimating robot may have stopped."""
    todo = ~done
    if not todo.any():
        return 1
    return int(rule.earliest(nhat[todo], run[todo], delta, sigma).max())


def run_estimation(
    ring: Ring,
    q0,
    *,
    strategy: str = defaults.ESTIMATION_STRATEGY,
    alpha: float = defaults.ESTIMATION_ALPHA,
    dt: float = defaults.ESTIMATION_DT,
    max_steps: int = defaults.ESTIMATION_MAX_STEPS,
    excitation=defaults.EXCITATION,
    rule: StopRule | None = None,
    continue_for: float = 0.0,
    record_every: int | None = defaults.RECORD_EVERY,
    history: bool = True,
    truth=None,
    settle_until_stop: bool = False,
    engine: str = "auto",
    progress: Progress | None = None,
) -> EstimationPhase:
    """Run the estimation phase (paper, Section III) on every chain of the ring at once.

    Vertex robots hold still; towards its predecessor each one acts as the virtual robot ``n``
    (alternating velocity ``excitation``, ``-excitation``, ...), towards its successor it is a
    still neighbour. Non-vertex robots run ``laws.midpoint_law``. Each vertex robot turns its
    measured ratio into an estimate (``estimators.estimate_count``) and applies the stopping
    rule. The phase ends when every vertex robot has stopped (or after ``max_steps``).

    Parameters
    ----------
    continue_for : float
        After the phase's end, keep simulating ``ceil(continue_for * steps)`` more steps (capped
        at ``max_steps``) so that ``settled_step`` can be checked over a longer horizon. The
        returned state is always the one at the phase's end.
    history : bool
        Keep the ratio and estimate of every instant (``False``: only the last one, so that
        memory does not grow with the run).
    truth : array of int, optional
        True chain sizes; if given, ``settled`` is tracked as the run goes (no history needed).
    settle_until_stop : bool
        Judge ``settled`` only up to each robot's own stop (then a run's ``settled`` does not
        depend on how long the rest of a batch keeps going).
    engine : ``"auto"``, ``"numpy"`` or ``"fused"``
        ``numpy`` is the reference; ``fused`` runs the same laws compiled with numba (extra
        ``compiled``); ``auto`` takes ``fused`` when numba is installed and the run has at least
        ``AUTO_FUSED_ROBOTS`` robots in all. Both give the same numbers.

    Examples
    --------
    >>> ring = Ring(21, (0, 20), min_vertices=1)
    >>> q0 = np.zeros((21, 2)); q0[1:20, 0] = np.arange(1, 20)
    >>> est = run_estimation(ring, q0, strategy="two-instant", alpha=0.5, dt=0.01)
    >>> int(est.estimate[0])
    20
    """
    strategy = STRATEGIES.canonical(strategy)
    sigma = strategy_sigma(strategy)
    if strategy in EVENT_STRATEGIES:
        return _by_events(ring, q0, strategy, alpha, dt, max_steps, excitation, continue_for,
                          record_every, history, truth, engine, progress)
    rule = rule or StopRule()
    q = _check_q0(ring, q0, copy=False)
    batch, shape = q.shape[:-2], q.shape
    if not np.all(np.linalg.norm(np.asarray(excitation, dtype=float), axis=-1) > 0):
        raise ValueError("the excitation velocity must be non-zero")
    kind = _engine(engine, int(np.prod(q.shape[:-1], dtype=np.int64)))
    stepper = (_FusedEstimation if kind == "fused" else _NumpyEstimation)(
        ring, q, excitation, alpha, dt, sigma)
    del q
    books = _Bookkeeping(batch + (ring.m,), rule, alpha * dt, sigma, strategy, history, truth,
                         settle_until_stop, max_steps, continue_for, compiled=kind == "fused")
    rec = _Recorder(record_every, dt)
    end_state, k = _estimation_loop(stepper, books, rec, ring, batch, record_every, rule,
                                    progress)
    if end_state is None:
        end_state = stepper.release()
        final = end_state
    else:
        final = stepper.state()
    rec.add(int(books.phase_end), end_state[0], end_state[1], force=True)
    rec.add(k, final[0], final[1], force=True)
    return books.phase(strategy, alpha, dt, sigma, k, end_state, rec.arrays(shape))


def _by_events(ring, q0, strategy, alpha, dt, max_steps, excitation, continue_for,
               record_every, history, truth, engine, progress) -> EstimationPhase:
    """``run_estimation`` for the strategies that count by events (``sim.event_count``)."""
    from .event_count import count_by_events

    q = _check_q0(ring, q0)
    kind = _engine(engine, int(np.prod(q.shape[:-1], dtype=np.int64)))
    return EstimationPhase(**count_by_events(
        ring, q, _Recorder(record_every, dt), strategy=strategy, alpha=alpha, dt=dt,
        max_steps=max_steps, excitation=excitation, continue_for=continue_for, history=history,
        truth=truth, progress=progress, compiled=kind == "fused"), engine=kind)


def _estimation_loop(stepper, books, rec, ring, batch, every, rule, progress):
    """Step in chunks until the phase has ended and its horizon is reached. Returns the state
    at the phase's end (``None`` when it is the stepper's last) and the last instant."""
    end_state = None

    def end_state_now():
        # the run stops here: hand over the state itself; else a copy, and go on
        if books.horizon == books.phase_end and hasattr(stepper, "release"):
            return None
        return stepper.state()

    chunk = _chunk(int(np.prod(batch, dtype=np.int64)), ring.m, ring.n, stepper.per_step)
    # small rings without history: up to this instant the stopping rule runs in the stepping
    # kernel, nothing per step leaves it, and a call may take RULED_CHUNK steps
    ruled_end = stepper.ruled_until(books)
    k = 0
    if books.process(0, stepper.measure()[None]):
        end_state = end_state_now()
    while True:
        if every is not None and k % every == 0:
            q_, v_, _ = stepper.state()
            rec.add(k, q_, v_)
        if books.phase_end is not None and k >= books.horizon:
            break
        ruled = k < ruled_end
        size = min(RULED_CHUNK if ruled else chunk,
                   (books.horizon if books.phase_end is not None else books.max_steps) - k)
        if ruled:
            size = min(size, ruled_end - k)
        if every is not None:
            size = min(size, every - k % every)
        if books.phase_end is None:
            # no vertex robot can finish before its run reaches its window: step no further
            # than the earliest instant at which all of them could have, so that the phase's
            # end always falls on a chunk's last instant and its state is at hand
            size = max(1, min(size, _earliest_end(rule, books.nhat, books.run, books.done,
                                                  books.delta, books.sigma)))
        if ruled:
            ended = stepper.step_ruled(k, size, books)
        else:
            ended = books.process(k + 1, stepper.step(size))
        if ended:
            end_state = end_state_now()
        k += size
        if progress is not None:
            progress(size)
    return end_state, k


class _Bookkeeping:
    """What the vertex robots do with their measurements during the estimation phase: the
    estimate, the stopping rule (``estimators.stop_update``, or its compiled twin
    ``fused_rule.stop_rule_steps`` over a whole chunk of instants), the history, and
    the tracking of ``settled`` against the truth."""

    def __init__(self, m_shape, rule, delta, sigma, strategy, history, truth,
                 settle_until_stop, max_steps, continue_for, compiled=False):
        self.rule, self.delta, self.sigma, self.strategy = rule, delta, sigma, strategy
        self.history, self.settle_until_stop = history, settle_until_stop
        self.max_steps, self.continue_for = max_steps, continue_for
        self.nhat = np.full(m_shape, -1, dtype=np.int64)
        self.run = np.zeros(m_shape, dtype=np.int64)
        self.done = np.zeros(m_shape, dtype=bool)
        self.stopped = np.full(m_shape, -1, dtype=np.int64)
        self.estimate = np.zeros(m_shape, dtype=np.int64)
        self.ratios: list[np.ndarray] = []
        self.values: list[np.ndarray] = []
        self.truth = None if truth is None else np.asarray(truth)
        self.last_wrong = None if truth is None else np.full(m_shape, -1, dtype=np.int64)
        self.phase_end = None
        self.value_at_end = None
        self.horizon = max_steps
        from . import fused

        self.compiled = compiled and fused.available()

    def process(self, k0: int, ratios: np.ndarray) -> bool:
        """The instants ``k0, k0 + 1, ...`` of ``ratios`` (one row each); True when the phase
        ends at the last of them (a chunk never runs past the phase's end)."""
        if self.compiled:
            from .fused_rule import stop_rule_steps

            values, end = stop_rule_steps(self, k0, ratios)
        else:
            values, end = self._numpy_steps(k0, ratios)
        self._keep(ratios, values)
        return end

    def _numpy_steps(self, k0, ratios):
        values, end = [], False
        for j, ratio in enumerate(ratios):
            k = k0 + j
            x = estimate_count(ratio, self.delta, self.strategy)
            values.append(x)
            if self.last_wrong is not None:
                wrong = np.rint(np.nan_to_num(x, nan=-1.0)) != self.truth
                if self.settle_until_stop:
                    wrong &= ~self.done
                self.last_wrong[wrong] = k
            if self.phase_end is not None:
                continue
            self.nhat, self.run, final = stop_update(self.rule, x, self.nhat, self.run,
                                                     self.delta, self.sigma)
            newly = final & ~self.done
            self.stopped[newly] = k
            self.estimate[newly] = self.nhat[newly]
            self.done |= newly
            if self.done.all() or k >= self.max_steps:
                self.end_at(k, x)
                end = True
                assert j == len(ratios) - 1
        return np.asarray(values), end

    def end_at(self, k: int, x) -> None:
        self.phase_end, self.value_at_end = k, x
        self.horizon = min(self.max_steps, k + int(math.ceil(self.continue_for * k)))

    def _keep(self, ratios, values) -> None:
        if self.history:
            self.ratios.extend(ratios)
            self.values.extend(values)
        else:  # copies, so that the chunk's arrays can go
            self.ratios[:] = [ratios[-1].copy()]
            self.values[:] = [values[-1].copy()]

    def phase(self, strategy, alpha, dt, sigma, k, end_state, recorded) -> "EstimationPhase":
        done, estimate = self.done, self.estimate
        not_done = ~done
        if not_done.any():
            last = self.value_at_end[not_done]
            estimate[not_done] = np.where(np.isfinite(last), np.rint(np.nan_to_num(last)), -1)
        q_end, v_end, v_old_end = end_state
        steps, pos, vel = recorded
        lw = self.last_wrong
        return EstimationPhase(
            strategy=strategy, alpha=float(alpha), dt=float(dt), sigma=sigma,
            steps=int(self.phase_end), horizon=int(k), ratio=np.stack(self.ratios),
            value=np.stack(self.values), estimate=estimate, stopped_step=self.stopped,
            q=q_end, v=v_end, v_old=v_old_end, record_steps=steps, positions=pos,
            velocities=vel, complete=bool(done.all()),
            settled=None if lw is None else np.where(lw + 1 > k, -1, lw + 1),
            engine="fused" if self.compiled else "numpy")


def law_gains(law: str, alpha: float, dt: float, sigma: int = 1, beta: float = 0.0) -> dict:
    """A formation law and its gains as summaries report them: ``law``, ``alpha``, ``dt``,
    ``alpha_dt`` and ``sigma`` (the paper's law, 22) or ``beta`` (the fast law's momentum).

    Examples
    --------
    >>> law_gains("fast", 0.9, 1.0, beta=0.85)
    {'law': 'fast', 'alpha': 0.9, 'dt': 1.0, 'alpha_dt': 0.9, 'beta': 0.85}
    """
    the_law = FORMATION_LAWS.get(law)
    out = {"law": the_law.name, "alpha": float(alpha), "dt": float(dt),
           "alpha_dt": round(float(alpha) * float(dt), 12)}
    if the_law.momentum:
        out["beta"] = float(beta)
    if the_law.uses_sigma:
        out["sigma"] = int(sigma)
    return out


def law_text(gains: dict) -> str:
    """``law_gains`` in words, for figures and printed reports.

    Examples
    --------
    >>> law_text(law_gains("paper", 0.3, 0.2))
    "paper's law, sigma = 1, alpha*dt = 0.06"
    >>> law_text(law_gains("fast", 0.9, 1.0, beta=0.85))
    'fast law, alpha*dt = 0.9, beta = 0.85'
    """
    name = "paper's law" if gains["law"] == "paper" else f"{gains['law']} law"
    parts = [name] + ([f"sigma = {gains['sigma']}"] if "sigma" in gains else [])
    parts.append(f"alpha*dt = {gains['alpha_dt']:.4g}")
    if "beta" in gains:
        parts.append(f"beta = {gains['beta']:.4g}")
    return ", ".join(parts)


@dataclass
class FormationPhase:
    """What the formation phase produced.

    Attributes
    ----------
    sigma, alpha, dt, tolerance : the phase's parameters (``law``: ``paper`` or ``fast``,
        with its momentum ``beta``).
    counts : int array ``(m,)``
        Chain sizes the vertex robots used (estimated or true).
    steps : int
        Steps simulated.
    vertex_errors : array ``(steps + 1, ..., m)``
        ``||r_i - r*_i||`` per instant and vertex pair.
    vertex_speeds : array ``(steps + 1, ..., m)``
        Speed of each vertex robot per instant.
    max_speed : array ``(steps + 1, ...)``
        Largest robot speed per instant.
    q, v : final state.
    record_steps, positions, velocities : recorded trajectory.
    converged : int array ``(...)`` or None
        The formation's ``converged_step``, tracked as the run went.
    """

    sigma: int
    alpha: float
    dt: float
    tolerance: float
    counts: np.ndarray
    steps: int
    vertex_errors: np.ndarray
    vertex_speeds: np.ndarray
    max_speed: np.ndarray
    q: np.ndarray
    v: np.ndarray
    record_steps: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    converged: np.ndarray | None = None
    law: str = "paper"
    beta: float = 0.0
    #: The executor that ran the phase: ``numpy`` or ``fused``.
    engine: str = "numpy"

    def gains(self) -> dict:
        """The law that ran and its gains (``law_gains``).

        Examples
        --------
        >>> from polyformation.sim.simulation import run_scenario
        >>> run_scenario("triangle-7").formation.gains()
        {'law': 'paper', 'alpha': 0.3, 'dt': 0.2, 'alpha_dt': 0.06, 'sigma': 1}
        """
        return law_gains(self.law, self.alpha, self.dt, self.sigma, self.beta)

    def law_text(self) -> str:
        """The law and its gains in words, for figures and reports (``law_text``)."""
        return law_text(self.gains())

    @property
    def max_error(self) -> np.ndarray:
        """``max_i ||r_i - r*_i||`` per instant."""
        return self.vertex_errors.max(axis=-1)

    def converged_step(self) -> np.ndarray:
        """First instant after which the max vertex error stays below ``tolerance`` for the rest
        of the run; ``-1`` where it never does."""
        if self.converged is not None:
            return self.converged
        return first_ok_for_good(self.max_error < self.tolerance)


class _NumpyFormation:
    """The reference formation stepper: whole-ring NumPy expressions, one step at a time."""

    per_step = 3  # numbers kept per chain, run and step: vertex error, speed, largest speed

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, law=None, beta=0.0):
        self.law = FORMATION_LAWS.get("paper") if law is None else law
        self.sigma = sigma if self.law.uses_sigma else 1
        self.alpha, self.dt, self.ls, self.r_star, self.beta = alpha, dt, ls, r_star, beta
        self.s_idx = np.asarray(ring.vertices)
        self.s_next = np.roll(self.s_idx, -1)
        self.movers = self.s_idx[1:]  # vertex robots that follow their predecessor
        self.pm = (self.movers - 1) % ring.n
        self.anchor = ring.anchor
        self.Q, self.V, self.VO = _padded(q), _padded(v), _padded(v_old)

    def measure(self):
        qc, vc = self.Q[..., 1:-1, :], self.V[..., 1:-1, :]
        r = qc[..., self.s_idx, :] - qc[..., self.s_next, :]
        speed = np.linalg.norm(vc, axis=-1)
        return (np.linalg.norm(r - self.r_star, axis=-1), speed[..., self.s_idx],
                speed.max(axis=-1))

    def step(self, steps: int):
        outs = []
        law, a, dt, b, mv = self.law, self.alpha, self.dt, self.beta, self.movers
        for _ in range(steps):
            Q, V = self.Q, self.V
            qc, vc = Q[..., 1:-1, :], V[..., 1:-1, :]
            VM = V if self.sigma == 1 else self.VO
            vp = VM[..., :-2, :]
            new = law.non_vertex(qc, Q[..., :-2, :], Q[..., 2:, :], vc, vp, VM[..., 2:, :],
                                 dt, a, b)
            new[..., mv, :] = law.vertex(qc[..., mv, :], qc[..., self.pm, :], vc[..., mv, :],
                                         vp[..., mv, :], self.ls, dt, a, b)
            new[..., self.anchor, :] = laws.hold_law(qc[..., self.anchor, :])
            Q[..., 1:-1, :] = laws.move(qc, vc, self.dt)
            _wrap(Q)
            self.VO, self.V = V, _padded(new)
            outs.append(self.measure())
        return tuple(np.stack(x) for x in zip(*outs))

    def state(self):
        return self.Q[..., 1:-1, :].copy(), self.V[..., 1:-1, :].copy()


class _FusedFormation:
    """The numba formation stepper (``fused``)."""

    def __init__(self, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, every_step=True,
                 tolerance=0.0):
        from . import fused

        self.fused = fused
        self.every_step, self.tolerance = every_step, tolerance
        self.batch = q.shape[:-2]
        n = ring.n
        B = int(np.prod(self.batch, dtype=np.int64)) if self.batch else 1
        s_idx = np.asarray(ring.vertices, dtype=np.int64)
        movers = s_idx[1:]
        self.consts = {"s_idx": s_idx, "s_next": np.roll(s_idx, -1), "movers": movers,
                       "anchor": int(ring.anchor), "lstar": np.ascontiguousarray(ls.T),
                       "r_star": np.asarray(r_star, dtype=float), "alpha": float(alpha),
                       "dt": float(dt), "sigma": int(sigma)}
        def soa(x):
            return np.zeros((B, 2, n)) if x is None else fused.to_soa(x.reshape(B, n, 2))

        self.st = {"q": soa(q), "v": soa(v), "vo": soa(v_old)}
        self.n, self.m = n, ring.m
        # numbers kept per chain, run and step: the outputs with history, and the records of
        # long rings
        self.per_step = (3 if every_step else 0) + (4 if fused.records_needed(n) else 0)

    def measure(self):
        """Instant 0's vertex errors, vertex speeds and largest speed (as the reference),
        without copying the whole state."""
        c, q, v = self.consts, self.st["q"], self.st["v"]
        f = self.fused.from_soa
        r = f(q[..., c["s_idx"]]) - f(q[..., c["s_next"]])
        speed = np.hypot(v[:, 0], v[:, 1])
        shape = self.batch
        return (np.linalg.norm(r - c["r_star"], axis=-1).reshape(shape + (self.m,)),
                np.linalg.norm(f(v[..., c["s_idx"]]), axis=-1).reshape(shape + (self.m,)),
                speed.max(axis=-1).reshape(shape))

    def step(self, steps: int):
        """Every step's outputs with ``every_step``, else the last step's; and, per run, the
        last of these steps whose vertex errors were not all below the tolerance (the kernel
        tracks it, so no per-step arrays are needed)."""
        err, vs, ms, bad = self.fused.formation_steps(self.st, self.consts, steps,
                                                      self.every_step,
                                                      tolerance=self.tolerance)
        shape = (err.shape[0],) + self.batch
        return (err.reshape(shape + (self.m,)), vs.reshape(shape + (self.m,)),
                ms.reshape(shape), bad.reshape(self.batch))

    def state(self):
        shape = self.batch + (self.n, 2)
        f = self.fused.from_soa
        return f(self.st["q"]).reshape(shape), f(self.st["v"]).reshape(shape)

    def release(self):
        """The final state, freeing the previous velocities first (keeps the peak memory
        low)."""
        self.st.pop("vo")
        shape = self.batch + (self.n, 2)
        q = self.fused.from_soa(self.st.pop("q")).reshape(shape)
        return q, self.fused.from_soa(self.st.pop("v")).reshape(shape)


def run_formation(
    ring: Ring,
    r_star,
    counts,
    q0,
    v0=None,
    v_old0=None,
    *,
    sigma: int = defaults.FORMATION_SIGMA,
    alpha: float = defaults.FORMATION_ALPHA,
    dt: float = defaults.FORMATION_DT,
    max_steps: int = defaults.FORMATION_MAX_STEPS,
    tolerance: float = defaults.FORMATION_TOLERANCE,
    record_every: int | None = defaults.RECORD_EVERY,
    history: bool = True,
    engine: str = "auto",
    progress: Progress | None = None,
    law: str = "paper",
    beta: float = 0.0,
) -> FormationPhase:
    """Run a formation law (the paper's (22) unless ``law`` names another registered one,
    ``model.formation_laws``) for ``max_steps`` steps.

    Non-vertex robots run the law's ``non_vertex`` function (the paper's: ``laws.midpoint_law``),
    vertex robots ``s_1..s_{m-1}`` its ``vertex`` function with ``l* = r*_{j-1} / counts[j-1]``
    (``laws.vertex_law``), the anchor holds still; ``alpha`` is the gain, ``beta`` the momentum
    of a law that has one. On the fused engine a law with a hand-fused kernel (the paper's)
    runs it; any other runs its own functions compiled (``sim.fused_laws``, bit-equal).

    Parameters
    ----------
    record_every : int or None
        Keep every k-th state (``None``: none; memory stays bounded by the state).
    history : bool
        Keep the vertex errors and speeds of every instant (``False``: the last one only;
        ``converged_step`` is still exact). ``engine``: as for ``run_estimation``.

    Examples
    --------
    >>> ring = Ring(7, (0, 2, 5))
    >>> q0 = np.random.default_rng(1).uniform(-2, 2, (7, 2))
    >>> f = run_formation(ring, [[1, -2], [2, 2], [-3, 0]], [2, 3, 2], q0, alpha=0.3, dt=0.2,
    ...                   max_steps=2000)
    >>> bool(f.max_error[-1] < 1e-9)
    True
    """
    if sigma not in (1, 2) or law not in FORMATION_LAWS:
        raise ValueError(f"sigma must be 1 or 2 and law one of {FORMATION_LAWS.names()}, got "
                         f"{sigma!r}, {law!r}")
    the_law = FORMATION_LAWS.get(law)
    q = _check_q0(ring, q0, copy=False)
    v = None if v0 is None else np.asarray(v0, dtype=float)
    v_old = None if v_old0 is None else np.asarray(v_old0, dtype=float)
    r_star = np.asarray(r_star, dtype=float)
    ls = vertex_offsets(ring, r_star, counts)
    kind = _engine(engine, int(np.prod(q.shape[:-1], dtype=np.int64)))
    stepper = _formation_stepper(kind, ring, q, v, v_old, ls, r_star, alpha, dt, sigma,
                                 history, tolerance, beta, the_law)
    del v, v_old  # the stepper holds its own copies
    out = _FormationRecord(q.shape[:-2], ring.m, max_steps, history, tolerance)
    rec = _Recorder(record_every, dt)
    k = _formation_loop(stepper, out, rec, ring, max_steps, record_every, progress)
    q, v = stepper.release() if hasattr(stepper, "release") else stepper.state()
    rec.add(k, q, v, force=True)
    steps, pos, vel = rec.arrays(q.shape)
    return FormationPhase(
        sigma=int(sigma), alpha=float(alpha), dt=float(dt), tolerance=float(tolerance),
        counts=np.asarray(counts), steps=int(max_steps), vertex_errors=out.errors,
        vertex_speeds=out.vspeeds, max_speed=out.maxspeed, q=q, v=v, record_steps=steps,
        positions=pos, velocities=vel,
        converged=np.where(out.last_bad + 1 > max_steps, -1, out.last_bad + 1),
        law=the_law.name, beta=float(beta), engine=kind)


def _formation_loop(stepper, out, rec, ring, max_steps, every, progress) -> int:
    """Step in chunks to ``max_steps``, keeping the outputs and every ``every``-th state."""
    e0, s0, m0 = stepper.measure()
    out.keep(0, e0[None], s0[None], np.asarray(m0)[None])
    chunk = _chunk(int(np.prod(out.batch, dtype=np.int64)), ring.m, ring.n, stepper.per_step)
    k = 0
    while True:
        if every is not None and k % every == 0:
            rec.add(k, *stepper.state())
        if k >= max_steps:
            return k
        size = min(chunk, max_steps - k)
        if every is not None:
            size = min(size, every - k % every)
        out.keep(k + 1, *stepper.step(size))
        k += size
        if progress is not None:
            progress(size)


def _formation_stepper(kind, ring, q, v, v_old, ls, r_star, alpha, dt, sigma, history,
                       tolerance, beta=0.0, law=None):
    zero = np.zeros_like(q)
    if kind == "fused" and law is not None and law.kernel != "fused":  # the law's own
        from .fused_laws import LawFormation  # functions, compiled

        return LawFormation(ring, q, zero if v is None else v,
                            zero if v_old is None else v_old, ls, r_star, alpha, dt, sigma,
                            law, float(beta))
    if kind == "fused":  # without history only the last instant's largest speed is kept
        return _FusedFormation(ring, q, v, v_old, ls, r_star, alpha, dt, sigma, history,
                               tolerance)
    return _NumpyFormation(ring, q, zero if v is None else v, zero if v_old is None else v_old,
                           ls, r_star, alpha, dt, sigma, law, float(beta))


class _FormationRecord:
    """The formation phase's per-instant outputs (every instant, or the last one without
    history) and the last instant off tolerance of each run."""

    def __init__(self, batch, m, max_steps, history, tolerance):
        self.batch, self.history, self.tolerance = batch, history, tolerance
        rows = max_steps + 1 if history else 1
        self.errors = np.empty((rows,) + batch + (m,))
        self.vspeeds = np.empty_like(self.errors)
        self.maxspeed = np.empty((rows,) + batch)
        self.last_bad = np.full(batch, -1, dtype=np.int64)

    def keep(self, k0, err, vs, ms, bad=None):
        """Store a chunk's outputs (instants ``k0 ..``) and track the last instant with a
        vertex error not below the tolerance; ``bad``: that instant's offset in the chunk
        per run, -1 for none (the fused stepper tracks it itself)."""
        if bad is None:
            out = ~(err.max(axis=-1) < self.tolerance)
            steps_ = np.arange(err.shape[0]).reshape((-1,) + (1,) * len(self.batch))
            bad = np.where(out, steps_, -1).max(axis=0)
        self.last_bad[...] = np.maximum(self.last_bad, np.where(bad >= 0, k0 + bad, -1))
        if self.history:
            self.errors[k0:k0 + err.shape[0]] = err
            self.vspeeds[k0:k0 + err.shape[0]] = vs
            self.maxspeed[k0:k0 + err.shape[0]] = ms
        else:
            self.errors[0], self.vspeeds[0], self.maxspeed[0] = err[-1], vs[-1], ms[-1]
