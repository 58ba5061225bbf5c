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
>>> from polyformation.ring import Ring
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

from . import defaults, laws
from .estimators import StopRule, estimate_count, stop_update, strategy_sigma
from .ring import Ring

__all__ = ["EstimationPhase", "FormationPhase", "run_estimation", "run_formation", "l_star",
           "first_ok_for_good"]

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


def _check_q0(ring: Ring, q0) -> np.ndarray:
    q0 = np.array(q0, dtype=float)
    if q0.ndim < 2 or q0.shape[-2:] != (ring.n, 2):
        raise ValueError(f"initial positions must have shape (..., {ring.n}, 2), got {q0.shape}")
    if not np.all(np.isfinite(q0)):
        raise ValueError("initial positions must be finite")
    return q0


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

    Examples
    --------
    >>> ring = Ring(21, (0, 20), min_vertices=1)
    >>> q0 = np.zeros((21, 2)); q0[1:20, 0] = np.arange(1, 20)
    >>> est = run_estimation(ring, q0, strategy="two-instant", alpha=0.5, dt=0.01)
    >>> int(est.estimate[0])
    20
    """
    sigma = strategy_sigma(strategy)
    rule = rule or StopRule()
    q = _check_q0(ring, q0)
    batch = q.shape[:-2]
    delta = alpha * dt
    # chain i is estimated by s_{i+1}: arrays over chains use these robots
    est_idx = np.roll(np.asarray(ring.vertices), -1)
    pred_of_est = (est_idx - 1) % ring.n
    vidx = np.asarray(ring.vertices)

    # padded state: Q positions, V velocities (= what each robot reports to its successor),
    # TP what each robot reports to its predecessor (a vertex robot: its virtual velocity);
    # OV, OTP the same reports one instant earlier (for sigma = 2; nothing was sent before 0)
    Q = _padded(q)
    V = np.zeros_like(Q)
    OV = np.zeros_like(Q)
    OTP = np.zeros_like(Q)
    virt = np.broadcast_to(np.asarray(excitation, dtype=float), batch + (ring.m, 2)).copy()
    if not np.all(np.linalg.norm(virt, axis=-1) > 0):
        raise ValueError("the excitation velocity must be non-zero")

    m_shape = batch + (ring.m,)
    nhat = np.full(m_shape, -1, dtype=np.int64)
    run = np.zeros(m_shape, dtype=np.int64)
    done = np.zeros(m_shape, dtype=bool)
    stopped = np.full(m_shape, -1, dtype=np.int64)
    estimate = np.zeros(m_shape, dtype=np.int64)
    ratios: list[np.ndarray] = []
    values: list[np.ndarray] = []
    rec = _Recorder(record_every, dt)
    if truth is not None:
        truth = np.asarray(truth)
        last_wrong = np.full(m_shape, -1, dtype=np.int64)
    value_at_end = None

    end_state = None
    phase_end = None
    horizon = max_steps
    k = 0
    while True:
        TP = V.copy()
        TP[..., est_idx + 1, :] = virt
        _wrap(TP)
        # a vertex robot's own velocity is zero: towards its successor it is a still neighbour
        ratio = laws.velocity_ratio(V[..., pred_of_est + 1, :], virt)
        x = estimate_count(ratio, delta, strategy)
        if history or not ratios:
            ratios.append(ratio)
            values.append(x)
        else:
            ratios[0], values[0] = ratio, x
        if truth is not None:
            last_wrong[np.rint(np.nan_to_num(x, nan=-1.0)) != truth] = k
        if phase_end is None:
            nhat, run, final = stop_update(rule, x, nhat, run, delta, sigma)
            newly = final & ~done
            stopped[newly] = k
            estimate[newly] = nhat[newly]
            done |= newly
            if done.all() or k >= max_steps:
                phase_end = k
                value_at_end = x
                end_state = (Q[..., 1:-1, :].copy(), V[..., 1:-1, :].copy(),
                             OV[..., 1:-1, :].copy())
                extra = int(math.ceil(continue_for * k))
                horizon = min(max_steps, k + extra)
        rec.add(k, Q[..., 1:-1, :], V[..., 1:-1, :], force=(phase_end == k))
        if phase_end is not None and k >= horizon:
            break
        src_prev, src_next = (V, TP) if sigma == 1 else (OV, OTP)
        qc = Q[..., 1:-1, :]
        mid = laws.midpoint_law(qc, Q[..., :-2, :], Q[..., 2:, :], src_prev[..., :-2, :],
                                src_next[..., 2:, :], alpha)
        mid[..., vidx, :] = laws.hold_law(qc[..., vidx, :])
        Q[..., 1:-1, :] = laws.move(qc, V[..., 1:-1, :], dt)
        _wrap(Q)
        OV, OTP = V, TP
        V = _padded(mid)
        virt = laws.excitation_law(virt)
        k += 1
        if progress is not None and k % 1000 == 0:
            progress(1000)
    rec.add(k, Q[..., 1:-1, :], V[..., 1:-1, :], force=True)

    not_done = ~done
    if not_done.any():
        last = value_at_end[not_done]
        estimate[not_done] = np.where(np.isfinite(last), np.rint(np.nan_to_num(last)), -1)
    q_end, v_end, v_old_end = end_state
    steps, pos, vel = rec.arrays(q.shape)
    return EstimationPhase(
        strategy=strategy,
        alpha=float(alpha),
        dt=float(dt),
        sigma=sigma,
        steps=int(phase_end),
        horizon=int(k),
        ratio=np.stack(ratios),
        value=np.stack(values),
        estimate=estimate,
        stopped_step=stopped,
        q=q_end,
        v=v_end,
        v_old=v_old_end,
        record_steps=steps,
        positions=pos,
        velocities=vel,
        complete=bool(done.all()),
        settled=None if truth is None else np.where(last_wrong + 1 > k, -1, last_wrong + 1),
    )


@dataclass
class FormationPhase:
    """What the formation phase produced.

    Attributes
    ----------
    sigma, alpha, dt, tolerance : the phase's parameters.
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

    @property
    def max_error(self) -> np.ndarray:
        """``max_i ||r_i - r*_i||`` per instant."""
        return self.vertex_errors.max(axis=-1)

    def converged_step(self) -> np.ndarray:
        """First instant after which the max vertex error stays below ``tolerance`` for the rest
        of the run; ``-1`` where it never does."""
        return first_ok_for_good(self.max_error < self.tolerance)


def l_star(ring: Ring, r_star, counts) -> np.ndarray:
    """Offsets ``l*`` per robot: ``r*_{j-1} / n^s_{j-1}`` at vertex ``s_j`` (``j >= 1``), else 0.

    Examples
    --------
    >>> l_star(Ring(7, (0, 2, 5)), [[1, -2], [2, 2], [-3, 0]], [2, 3, 2])[[2, 5]].tolist()
    [[0.5, -1.0], [0.6666666666666666, 0.6666666666666666]]
    """
    r_star = np.asarray(r_star, dtype=float)
    counts = np.asarray(counts)
    out = np.zeros((ring.n, 2))
    for j in range(1, ring.m):
        out[ring.vertices[j]] = r_star[j - 1] / counts[j - 1]
    return out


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
    progress: Progress | None = None,
) -> FormationPhase:
    """Run the formation law (22) for ``max_steps`` steps.

    Non-vertex robots run ``laws.midpoint_law``, vertex robots ``s_1..s_{m-1}`` run
    ``laws.vertex_law`` with ``l* = r*_{j-1} / counts[j-1]``, the anchor holds still.

    Examples
    --------
    >>> ring = Ring(7, (0, 2, 5))
    >>> q0 = np.random.default_rng(1).uniform(-2, 2, (7, 2))
    >>> f = run_formation(ring, [[1, -2], [2, 2], [-3, 0]], [2, 3, 2], q0, alpha=0.3, dt=0.2,
    ...                   max_steps=2000)
    >>> bool(f.max_error[-1] < 1e-9)
    True
    """
    if sigma not in (1, 2):
        raise ValueError(f"sigma must be 1 or 2, got {sigma!r}")
    q = _check_q0(ring, q0)
    v = np.zeros_like(q) if v0 is None else np.array(v0, dtype=float)
    v_old = np.zeros_like(q) if v_old0 is None else np.array(v_old0, dtype=float)
    r_star = np.asarray(r_star, dtype=float)
    ls = l_star(ring, r_star, counts)
    s_idx = np.asarray(ring.vertices)
    s_next = np.roll(s_idx, -1)
    movers = s_idx[1:]  # vertex robots that follow their predecessor
    anchor = ring.anchor
    errors = np.empty((max_steps + 1,) + q.shape[:-2] + (ring.m,))
    vspeeds = np.empty_like(errors)
    maxspeed = np.empty((max_steps + 1,) + q.shape[:-2])
    rec = _Recorder(record_every, dt)
    Q, V, VO = _padded(q), _padded(v), _padded(v_old)

    for k in range(max_steps + 1):
        qc, vc = Q[..., 1:-1, :], V[..., 1:-1, :]
        r = qc[..., s_idx, :] - qc[..., s_next, :]
        errors[k] = np.linalg.norm(r - r_star, axis=-1)
        speed = np.linalg.norm(vc, axis=-1)
        vspeeds[k] = speed[..., s_idx]
        maxspeed[k] = speed.max(axis=-1)
        rec.add(k, qc, vc, force=(k == max_steps))
        if k == max_steps:
            break
        VM = V if sigma == 1 else VO
        vp = VM[..., :-2, :]
        new = laws.midpoint_law(qc, Q[..., :-2, :], Q[..., 2:, :], vp, VM[..., 2:, :], alpha)
        pm = (movers - 1) % ring.n
        new[..., movers, :] = laws.vertex_law(qc[..., movers, :], qc[..., pm, :],
                                              vp[..., movers, :], ls[movers], alpha)
        new[..., anchor, :] = laws.hold_law(qc[..., anchor, :])
        Q[..., 1:-1, :] = laws.move(qc, vc, dt)
        _wrap(Q)
        VO, V = V, _padded(new)
        if progress is not None and (k + 1) % 1000 == 0:
            progress(1000)

    q, v = Q[..., 1:-1, :].copy(), V[..., 1:-1, :].copy()
    steps, pos, vel = rec.arrays(q.shape)
    return FormationPhase(
        sigma=int(sigma),
        alpha=float(alpha),
        dt=float(dt),
        tolerance=float(tolerance),
        counts=np.asarray(counts),
        steps=int(max_steps),
        vertex_errors=errors,
        vertex_speeds=vspeeds,
        max_speed=maxspeed,
        q=q,
        v=v,
        record_steps=steps,
        positions=pos,
        velocities=vel,
    )
