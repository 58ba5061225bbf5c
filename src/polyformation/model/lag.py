"""Exact stability of the formation laws on a body that lags (beyond the paper): each robot's
flown velocity ``w`` follows its commanded velocity ``v`` with a first-order lag ``tau``,
``dw/dt = (v - w) / tau``, while the laws keep sensing flown positions and hearing commanded
velocities.

Over one interval of ``dt`` with the command held, exactly (``a = exp(-dt / tau)``):

* ``w(k+1) = a w(k) + (1 - a) v(k)``,
* ``q(k+1) = q(k) + (dt - tau (1 - a)) v(k) + tau (1 - a) w(k)``.

``tau = 0`` is the paper's integrator ``q(k+1) = q(k) + dt v(k)``. Every robot's body is the
same, so the law's path-graph modes (``model.stability``: one number ``c`` a mode) still
decouple; a mode of the paper's law (sigma = 1) or of the fast law is a 3 x 3 matrix in
``(q, v, w)``, one of the paper's law with sigma = 2 a 4 x 4 one. ``lagged_matrix`` adds the
lag to any assembled chain or ring matrix, so that every per-mode figure can be checked
against ``numpy.linalg.eigvals`` of the whole.

The fast law predicts its neighbours one interval ahead from their *commands* (``q + dt v``),
which a lagging body does not fly: its stable gains shrink with ``tau``
(``max_stable_delta``), and a gain stable on the integrator can be unstable on the body.

Examples
--------
>>> from polyformation.model.stability import formation_modes, fast_best_gains
>>> delta, beta, _ = fast_best_gains(20)
>>> c = formation_modes(20)
>>> round(lag_spectral_radius("fast", c, delta, 0.05, 0.0, beta=beta), 4)  # no lag
0.9244
>>> lag_spectral_radius("fast", c, delta, 0.05, 0.1, beta=beta) > 1  # a 0.1 s lag
True
"""

from __future__ import annotations

import math

import numpy as np

#: The laws this module analyses.
LAWS = ("paper", "fast")

__all__ = ["largest_stable", "lag_factor", "lagged_matrix", "lag_mode_radii", "lag_spectral_radius",
           "max_stable_delta"]


def lag_factor(dt: float, tau: float) -> float:
    """``exp(-dt / tau)``: the share of its flown velocity a body keeps over one interval
    (0 without lag).

    Examples
    --------
    >>> lag_factor(0.05, 0.0), round(lag_factor(0.05, 0.05), 6)
    (0.0, 0.367879)
    """
    if tau < 0:
        raise ValueError(f"the lag must be >= 0, got {tau}")
    return 0.0 if tau == 0 else math.exp(-dt / tau)


def lagged_matrix(M: np.ndarray, n: int, dt: float, tau: float, command: int = 1) -> np.ndarray:
    """An assembled matrix of a law on the integrator (its first ``n`` rows ``q(k+1) = q(k) +
    dt v(k)``, the command ``v`` in column block ``command``) on a body that lags ``tau``: the
    flown velocities ``w`` appended as the last ``n`` states.

    Examples
    --------
    >>> from polyformation.model.stability import formation_matrix
    >>> lagged_matrix(formation_matrix(3, 0.5, 0.05, 1), 3, 0.05, 0.1).shape
    (9, 9)
    """
    a = lag_factor(dt, tau)
    s = M.shape[0]
    v = slice(command * n, (command + 1) * n)
    eye = np.eye(n)
    L = np.zeros((s + n, s + n))
    L[:s, :s] = M
    L[:n, v] = (dt - tau * (1.0 - a)) * eye
    L[:n, s:] = tau * (1.0 - a) * eye
    L[s:, v] = (1.0 - a) * eye
    L[s:, s:] = a * eye
    return L


def _mode_matrices(law: str, c, delta: float, dt: float, tau: float, beta: float,
                   sigma: int) -> np.ndarray:
    """Each mode's matrix in ``(q, v[, v_old], w)``, in steps of ``dt``."""
    c = np.asarray(c, dtype=float)
    a = lag_factor(dt, tau)
    g = delta / dt  # the gain
    mu = 1.0 - c
    if law == "paper" and sigma == 2:  # (q, v_old, v, w): v(k+1) = -g mu q + c v_old
        out = np.zeros(c.shape + (4, 4))
        cmd = 2
        out[..., 1, 2] = 1.0
        out[..., 2, 0] = -g * mu
        out[..., 2, 1] = c
    else:
        out = np.zeros(c.shape + (3, 3))
        cmd = 1
        if law == "paper":
            out[..., 1, 0], out[..., 1, 1] = -g * mu, c
        elif law == "fast":
            out[..., 1, 0], out[..., 1, 1] = -g * mu, beta - delta * mu
        else:
            raise ValueError(f"no lag analysis for the law {law!r}")
    w = out.shape[-1] - 1
    out[..., 0, 0] = 1.0
    out[..., 0, cmd] = dt - tau * (1.0 - a)
    out[..., 0, w] = tau * (1.0 - a)
    out[..., w, cmd] = 1.0 - a
    out[..., w, w] = a
    return out


def lag_mode_radii(law: str, c, delta: float, dt: float, tau: float, *, beta: float = 0.0,
                   sigma: int = 1) -> np.ndarray:
    """Each mode's spectral radius for the law ``paper`` (``sigma`` 1 or 2) or ``fast``
    (momentum ``beta``) with ``delta = gain * dt`` on a body that lags ``tau``.

    Examples
    --------
    >>> lag_mode_radii("paper", np.array([0.0]), 0.25, 1.0, 0.0).round(12)
    array([0.5])
    """
    c = np.asarray(c, dtype=float)
    if c.size == 0:
        return np.zeros(0)
    return np.abs(np.linalg.eigvals(_mode_matrices(law, c, delta, dt, tau, beta,
                                                   sigma))).max(axis=-1)


def lag_spectral_radius(law: str, c, delta: float, dt: float, tau: float, *,
                        beta: float = 0.0, sigma: int = 1) -> float:
    """The largest mode radius (0 for no modes).

    Examples
    --------
    >>> lag_spectral_radius("paper", np.zeros(0), 0.5, 0.05, 0.1)
    0.0
    """
    r = lag_mode_radii(law, c, delta, dt, tau, beta=beta, sigma=sigma)
    return float(r.max()) if r.size else 0.0


def max_stable_delta(law: str, c, dt: float, tau: float, *, beta: float = 0.0,
                     sigma: int = 1, top: float = 4.0, grid: int = 400) -> float:
    """The largest ``delta`` below which every ``delta`` is stable for the law on the lagging
    body: the first unstable ``delta`` on a grid of ``(0, top]``, refined by bisection to
    1e-9 (``top`` if none is).

    Examples
    --------
    >>> from polyformation.model.stability import formation_modes
    >>> round(max_stable_delta("paper", formation_modes(20), 0.05, 0.0), 6)  # Jury: 1
    1.0
    """
    def stable(d):
        return lag_spectral_radius(law, c, d, dt, tau, beta=beta, sigma=sigma) < 1.0

    return largest_stable(stable, top, grid, 1e-9)


def largest_stable(stable, top: float, grid: int, tol: float) -> float:
    """The largest ``delta`` below which ``stable(delta)`` holds: the first ``delta`` of a
    grid of ``(0, top]`` where it does not, refined by bisection to ``tol`` (``top`` if it
    holds everywhere).

    Examples
    --------
    >>> round(largest_stable(lambda d: d < 0.3, 1.0, 10, 1e-9), 6)
    0.3
    """
    prev = 0.0
    for d in np.linspace(top / grid, top, grid):
        if not stable(float(d)):
            lo, hi = prev, float(d)
            while hi - lo > tol:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return lo
        prev = float(d)
    return top
