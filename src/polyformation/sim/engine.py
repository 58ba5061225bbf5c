"""The vectorized ring engine: the estimation phase on all chains at once (the formation phase
that follows it is ``sim.formation_phase``).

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

import numpy as np

from .. import defaults
from ..model import laws
from ..model.estimators import (EVENT_STRATEGIES, STRATEGIES, StopRule, estimate_count, stop_update,
                                strategy_sigma)
from ..model.ring import Ring, l_star, vertex_offsets
from .formation_phase import FormationPhase, law_gains, law_text, run_formation
from .phase_common import (Progress, _check_q0, _chunk, _engine, _padded, _Recorder, _wrap,
                           first_ok_for_good)

__all__ = ["EstimationPhase", "FormationPhase", "run_estimation", "run_formation", "l_star",
           "vertex_offsets", "first_ok_for_good", "law_gains", "law_text"]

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


#: Most steps per kernel call when the stopping rule runs in the kernel.
RULED_CHUNK = 1024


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
    rec = _Recorder(record_every, dt, progress=progress, phase="estimation")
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
        ring, q, _Recorder(record_every, dt, progress=progress, phase="estimation"),
        strategy=strategy, alpha=alpha, dt=dt,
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
