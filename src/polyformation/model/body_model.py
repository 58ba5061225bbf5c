"""A body's closed loop as the formation laws see it (beyond the paper): what a body is
identified to be (``BodyResponse``, ``runtime.identify``), and the exact stability of a law on
a body that tracks its setpoints through a second-order loop with a delay (``Tracking``).

A Crazyflie is sent setpoints on the path its commands integrate, ``r' = v`` (the velocity fed
forward). Its controller tracks them through attitude and thrust loops; crazyflow's drone is
fitted well (5 mm rms on a 0.5 m/s step) by

    x'' = omega^2 (r(t - d) - x) + 2 zeta omega (kappa r'(t - d) - x')

with ``omega`` about 5 rad/s, ``zeta`` about 0.8, a delay ``d`` about 0.15 s and a velocity
gain ``kappa`` about 1.45 (``fit_tracking``). A first-order lag (``model.lag``) has the same
peak tracking error but no overshoot and no delay; it calls the fast law on sensed positions
stable at the gains that crazyflow shows oscillating, and this model does not.

Over one interval of the law with its command ``v`` held, the body's state ``y`` (position,
velocity, the delayed reference, and the commands still in the delay) maps exactly as
``y' = P y + g v`` (``Tracking.interval``: matrix exponentials over substeps of at most
5 ms, the delay rounded to a substep). Every robot's body is the same, so the law's path-graph
modes (``model.stability``) still decouple; ``mode_radii`` gives each mode's radius, checked
against the eigenvalues of the assembled chain.

Examples
--------
>>> from polyformation.model.stability import formation_modes
>>> body = Tracking(omega=5.0, zeta=0.8, delay=0.15, feedforward=1.45)
>>> c = formation_modes(3)
>>> spectral_radius("paper", c, 0.06, 0.2, body) < 1  # crazyflie-7's gains
True
>>> spectral_radius("fast", c, 0.64, 0.08, body, beta=0.35) > 1  # on sensed positions
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Optional

import numpy as np
from scipy.linalg import expm

from .lag import largest_stable

__all__ = ["BodyResponse", "Tracking", "mode_radii", "spectral_radius", "max_stable_delta",
           "fit_tracking", "LAWS"]

#: The laws analysed here (their per-mode rows).
LAWS = ("paper", "fast")
#: The longest substep of ``Tracking.interval`` (s).
SUBSTEP_S = 0.005


@dataclass(frozen=True)
class Tracking:
    """A body that tracks its setpoint path ``r`` (module doc): natural frequency ``omega``
    (rad/s), damping ``zeta``, delay ``delay`` (s), velocity feed-forward gain
    ``feedforward``.

    Examples
    --------
    >>> P, g = Tracking(5.0, 0.8).interval(0.1)
    >>> P.shape, g.shape
    ((3, 3), (3,))
    """

    omega: float
    zeta: float
    delay: float = 0.0
    feedforward: float = 1.0

    def _substeps(self, dt: float) -> tuple[int, float, int]:
        m = max(1, int(math.ceil(dt / SUBSTEP_S - 1e-9)))
        h = dt / m
        return m, h, int(round(self.delay / h))

    def interval(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(P, g)``: the body's state ``(x, x', r_d, buffer...)`` over one interval ``dt``
        with the command ``v`` held, ``y' = P y + g v`` (the buffer holds the commands of the
        last ``delay`` seconds, oldest first). Computed once per body and interval."""
        return _interval(self, float(dt))


@lru_cache(maxsize=64)
def _interval(body: Tracking, dt: float) -> tuple[np.ndarray, np.ndarray]:
    w, z, k = body.omega, body.zeta, body.feedforward
    A = np.array([[0.0, 1.0, 0.0], [-w * w, -2 * z * w, w * w], [0.0, 0.0, 0.0]])
    B = np.array([0.0, 2 * z * w * k, 1.0])
    m, h, D = body._substeps(dt)
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[:3, 3] = A, B
    E = expm(aug * h)
    phi, gam = E[:3, :3], E[:3, 3]
    s = 3 + D
    step = np.zeros((s + 1, s + 1))  # on (y, v): one substep
    step[:3, :3] = phi
    if D:
        step[:3, 3] = gam  # the oldest command in the buffer
        step[3:s - 1, 4:s] = np.eye(D - 1)
        step[s - 1, s] = 1.0  # the command now enters the buffer
    else:
        step[:3, s] = gam
    step[s, s] = 1.0
    full = np.linalg.matrix_power(step, m)
    return full[:s, :s], full[:s, s]


def _law_rows(law: str, c: np.ndarray, delta: float, dt: float, beta: float, sigma: int):
    """Each mode's law: ``v(k+1) = a q(k) + b v(k) [+ e v(k-1)]`` as ``(a, b, e)``."""
    g, mu = delta / dt, 1.0 - c
    if law == "paper":
        return (-g * mu, c, 0.0 * c) if sigma == 1 else (-g * mu, 0.0 * c, c)
    if law == "fast":
        return -g * mu, beta - delta * mu, 0.0 * c
    raise ValueError(f"no tracking analysis for the law {law!r}")


def mode_matrices(law: str, c, delta: float, dt: float, body: Tracking, *, beta: float = 0.0,
                  sigma: int = 1) -> np.ndarray:
    """Each mode's matrix over one interval, in ``(y, v[, v_old])``: the law senses the
    body's position ``x`` and the command flown over the interval is ``v``."""
    c = np.asarray(c, dtype=float)
    P, gv = body.interval(dt)
    s = P.shape[0]
    a, b, e = _law_rows(law, c, delta, dt, beta, sigma)
    size = s + (2 if sigma == 2 and law == "paper" else 1)
    out = np.zeros(c.shape + (size, size))
    out[..., :s, :s] = P
    out[..., :s, s] = gv
    out[..., s, 0] = a
    out[..., s, s] = b
    if size == s + 2:
        out[..., s, s + 1] = e
        out[..., s + 1, s] = 1.0
    return out


def mode_radii(law: str, c, delta: float, dt: float, body: Tracking, *, beta: float = 0.0,
               sigma: int = 1) -> np.ndarray:
    """Each mode's spectral radius for ``law`` on ``body``.

    Examples
    --------
    >>> mode_radii("paper", np.array([0.5]), 0.1, 0.1, Tracking(5.0, 0.8)).shape
    (1,)
    """
    c = np.asarray(c, dtype=float)
    if c.size == 0:
        return np.zeros(0)
    M = mode_matrices(law, c, delta, dt, body, beta=beta, sigma=sigma)
    return np.abs(np.linalg.eigvals(M)).max(axis=-1)


def spectral_radius(law: str, c, delta: float, dt: float, body: Tracking, *,
                    beta: float = 0.0, sigma: int = 1) -> float:
    """The largest mode radius (0 for no modes).

    Examples
    --------
    >>> spectral_radius("paper", np.zeros(0), 0.1, 0.1, Tracking(5.0, 0.8))
    0.0
    """
    r = mode_radii(law, c, delta, dt, body, beta=beta, sigma=sigma)
    return float(r.max()) if r.size else 0.0


def max_stable_delta(law: str, c, dt: float, body: Tracking, *, beta: float = 0.0,
                     sigma: int = 1, top: float = 4.0, grid: int = 200) -> float:
    """The largest ``delta`` below which every ``delta`` is stable for ``law`` on ``body``:
    the first unstable one on a grid of ``(0, top]``, refined by bisection to 1e-6.

    Examples
    --------
    >>> from polyformation.model.stability import formation_modes
    >>> body = Tracking(omega=5.0, zeta=0.8, delay=0.15, feedforward=1.45)
    >>> round(max_stable_delta("paper", formation_modes(3), 0.2, body), 3)
    0.263
    """
    c = np.asarray(c, dtype=float)

    def stable(d: float) -> bool:
        return spectral_radius(law, c, d, dt, body, beta=beta, sigma=sigma) < 1.0

    return largest_stable(stable, top, grid, 1e-6)


def fit_tracking(t, ref, flown) -> tuple[Tracking, float]:
    """The ``Tracking`` model that best fits a drone's flown positions ``flown`` to its
    setpoints ``ref`` at times ``t`` (one coordinate, starting at rest), by least squares;
    and its rms error (m).

    Examples
    --------
    >>> body = Tracking(5.0, 0.8, 0.1, 1.3)
    >>> t = np.arange(0, 4, 0.02)
    >>> ref = 0.5 * np.minimum(t, 2.0)  # a step of 0.5 m/s for 2 s, then rest
    >>> fit, rms = fit_tracking(t, ref, simulate(body, t, ref))
    >>> round(fit.omega, 2), round(fit.zeta, 2), round(fit.delay, 2), rms < 1e-3
    (5.0, 0.8, 0.1, True)
    """
    from scipy.optimize import least_squares

    t, ref, flown = (np.asarray(a, dtype=float) for a in (t, ref, flown))
    lo, hi = [0.5, 0.05, 0.0], [40.0, 3.0, 3.0]
    best = None
    for d in np.arange(0.0, 0.305, 0.01):  # the delay first on a grid (its misfit is rough)
        fit = least_squares(lambda p: simulate(Tracking(p[0], p[1], d, p[2]), t, ref) - flown,
                            [6.0, 0.7, 1.0], bounds=(lo, hi))
        if best is None or fit.cost < best[0]:
            best = (fit.cost, [fit.x[0], fit.x[1], d, fit.x[2]])
    fit = least_squares(lambda p: simulate(Tracking(*p), t, ref) - flown, best[1],
                        bounds=([0.5, 0.05, 0.0, 0.0], [40.0, 3.0, 0.3, 3.0]))
    return Tracking(*map(float, fit.x)), float(np.sqrt(np.mean(fit.fun ** 2)))


def simulate(body: Tracking, t, ref, h: float = 2e-3) -> np.ndarray:
    """Where ``body`` flies (one coordinate) following setpoints ``ref`` at times ``t``
    (linear between them; the velocity fed forward is their slope), from rest at ``ref[0]``,
    by semi-implicit Euler steps of ``h``.

    Examples
    --------
    >>> t = np.linspace(0, 5, 251)
    >>> round(float(simulate(Tracking(5.0, 0.8), t, np.ones_like(t))[-1]), 6)
    1.0
    """
    t, ref = np.asarray(t, dtype=float), np.asarray(ref, dtype=float)
    w, z, d, k = body.omega, body.zeta, body.delay, body.feedforward
    grid = np.arange(t[0], t[-1] + h / 2, h)
    slope = np.diff(ref) / np.diff(t)
    r_d = np.interp(grid - d, t, ref)
    idx = np.clip(np.searchsorted(t, grid - d, side="right") - 1, 0, len(slope) - 1)
    v_d = np.where(grid - d >= t[0], slope[idx], 0.0)
    x, xv = ref[0], 0.0
    out = np.empty_like(grid)
    for j in range(len(grid)):
        out[j] = x
        xv += h * (w * w * (r_d[j] - x) + 2 * z * w * (k * v_d[j] - xv))
        x += h * xv
    return np.interp(t, grid, out)


@dataclass(frozen=True)
class BodyResponse:
    """A body's closed loop as a velocity command sees it, identified from a step and a ramp
    (``runtime.identify``): ``lag_s``, the largest tracking error over the size of a velocity
    step (s; a first-order lag ``tau`` has exactly ``tau``, ``model.lag``'s model);
    ``overshoot``, how far the flown speed passes the new command, over the step's size;
    ``max_accel``, the largest acceleration flown in a step of ``step`` m/s (m/s^2);
    ``ramp_error``, the tracking error while the command ramps at 1 m/s^2 (m); ``tracking``,
    the fitted second-order model (``None``: the integrator, or a first-order lag).

    Examples
    --------
    >>> r = BodyResponse(lag_s=0.2, overshoot=0.47, max_accel=5.2, step=1.0)
    >>> round(r.travel_bound(0.92, 1.0), 3)
    1.112
    """

    lag_s: float
    overshoot: float
    max_accel: float
    step: float = 1.0
    ramp_error: float = 0.0
    tracking: Optional[Tracking] = None

    def travel_bound(self, distance: float, speed: float) -> float:
        """The least time to go ``distance`` from rest to rest at most at ``speed`` and
        ``max_accel`` (s): the travel-time bound that counts the body's acceleration."""
        a = self.max_accel
        if distance <= 0:
            return 0.0
        if distance >= speed * speed / a:
            return distance / speed + speed / a
        return 2.0 * math.sqrt(distance / a)
