"""Exact stability of the estimation and formation dynamics, per path-graph mode.

In steps (write ``u = dt * v``) every matrix of the paper depends on ``delta = alpha * dt`` alone.
All of them decouple into scalar modes with one number ``c`` each:

* estimation chain, ``n'`` moving robots between two still ends (``A`` for sigma = 1, ``A_r`` for
  sigma = 2): ``c_j = cos(j pi / (n' + 1))``, ``j = 1..n'`` (eigenvalues of ``T/2``);
* formation chain of ``N`` robots whose last one is the vertex robot (``A_f``):
  ``c_j = cos((2j - 1) pi / (2N))``, ``j = 1..N`` (the vertex robot follows its predecessor, a
  reflecting end).

Each mode contributes the roots of

* sigma = 1: ``lambda^2 - (1 + c) lambda + c + delta (1 - c) = 0``,
* sigma = 2: ``lambda^3 - lambda^2 + (delta (1 - c) - c) lambda + c = 0``.

By Jury's criterion the first is Schur-stable iff ``0 < delta < 1`` and the second iff
``0 < delta < 1 + c``; so the largest stable ``delta`` is 1 for sigma = 1 and ``1 + min_j c_j`` for
sigma = 2. The paper's Theorems 1 and 3 give sufficient bounds only; they are here for comparison.

The assembled matrices are here too (``estimation_matrix``, ``formation_matrix``,
``ring_formation_matrix``) so that every closed form can be checked against ``numpy.linalg.eigvals``.

Examples
--------
>>> round(estimation_spectral_radius(19, 0.005, sigma=1), 6)
0.994987
>>> round(max_stable_delta(formation_modes(20), sigma=2), 6)
0.003083
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "path_modes",
    "formation_modes",
    "last_chain_modes",
    "mode_radii",
    "spectral_radius",
    "estimation_spectral_radius",
    "formation_spectral_radius",
    "max_stable_delta",
    "paper_bound",
    "best_delta",
    "predicted_steps",
    "estimation_matrix",
    "formation_matrix",
    "ring_formation_matrix",
    "fast_mode_radii",
    "fast_spectral_radius",
    "fast_max_stable_delta",
    "fast_best_gains",
    "fast_formation_matrix",
    "ring_fast_matrix",
    "transient_peak",
]


def path_modes(nprime: int) -> np.ndarray:
    """Modes ``c_j = cos(j pi / (n'+1))`` of a chain of ``n'`` moving robots between still ends.

    Examples
    --------
    >>> path_modes(3).round(4)
    array([ 0.7071,  0.    , -0.7071])
    """
    j = np.arange(1, int(nprime) + 1)
    return np.cos(j * np.pi / (nprime + 1))


def formation_modes(n_chain: int) -> np.ndarray:
    """Modes ``c_j = cos((2j-1) pi / (2N))`` of a formation chain of ``N`` robots (vertex last).

    Examples
    --------
    >>> formation_modes(1).round(12)
    array([0.])
    """
    j = np.arange(1, int(n_chain) + 1)
    return np.cos((2 * j - 1) * np.pi / (2 * n_chain))


def last_chain_modes(n_chain: int) -> np.ndarray:
    """Modes of the chain that ends at the anchor ``s_0``: its ``N - 1`` non-vertex robots sit
    between two robots that do not depend on them, like an estimation chain.

    Examples
    --------
    >>> last_chain_modes(1).size
    0
    """
    return path_modes(n_chain - 1)


def mode_radii(c, delta: float, sigma: int) -> np.ndarray:
    """Largest root magnitude of each mode's characteristic polynomial.

    Examples
    --------
    >>> mode_radii(np.array([0.0]), 0.25, sigma=1)
    array([0.5])
    """
    c = np.asarray(c, dtype=float)
    if c.size == 0:
        return np.zeros(0)
    if sigma == 1:
        b = -(1.0 + c)
        a0 = c + delta * (1.0 - c)
        disc = np.sqrt((b * b - 4.0 * a0).astype(complex))
        return np.maximum(np.abs((-b + disc) / 2.0), np.abs((-b - disc) / 2.0))
    if sigma == 2:
        comp = np.zeros(c.shape + (3, 3))
        comp[..., 0, 0] = 1.0
        comp[..., 0, 1] = -(delta * (1.0 - c) - c)
        comp[..., 0, 2] = -c
        comp[..., 1, 0] = 1.0
        comp[..., 2, 1] = 1.0
        return np.abs(np.linalg.eigvals(comp)).max(axis=-1)
    raise ValueError(f"sigma must be 1 or 2, got {sigma!r}")


def spectral_radius(c, delta: float, sigma: int) -> float:
    """Spectral radius of the whole chain: the largest mode radius (0 for a chain with no modes).

    Examples
    --------
    >>> spectral_radius(path_modes(0), 0.5, 1)
    0.0
    """
    r = mode_radii(c, delta, sigma)
    return float(r.max()) if r.size else 0.0


def estimation_spectral_radius(nprime: int, delta: float, sigma: int) -> float:
    """Spectral radius of ``A`` (sigma = 1) or ``A_r`` (sigma = 2) for ``n'`` moving robots.

    Examples
    --------
    >>> estimation_spectral_radius(40, 0.005, 2) > 1.0
    True
    """
    return spectral_radius(path_modes(nprime), delta, sigma)


def formation_spectral_radius(n_chain: int, delta: float, sigma: int) -> float:
    """Spectral radius of the formation chain matrix ``A_f`` for a chain of ``N`` robots.

    Examples
    --------
    >>> formation_spectral_radius(20, 0.025, 2) > 1.0
    True
    """
    return spectral_radius(formation_modes(n_chain), delta, sigma)


def max_stable_delta(c, sigma: int) -> float:
    """Supremum of the ``delta`` for which every mode is Schur-stable (Jury's criterion).

    Stable exactly on ``0 < delta < max_stable_delta``; ``inf`` for a chain with no modes.

    Examples
    --------
    >>> max_stable_delta(path_modes(5), 1)
    1.0
    >>> round(max_stable_delta(path_modes(30), 2), 6)
    0.005131
    """
    c = np.asarray(c, dtype=float)
    if c.size == 0:
        return math.inf
    if sigma == 1:
        return 1.0
    if sigma == 2:
        return float(1.0 + c.min())
    raise ValueError(f"sigma must be 1 or 2, got {sigma!r}")


def paper_bound(n: int, sigma: int) -> float:
    """The paper's sufficient bound on ``delta``: Theorem 1 (sigma = 1) or Theorem 3 (sigma = 2).

    ``(1 - cos^2(pi/(n+1))) / (3 - cos^2(pi/(n+1)))`` and ``(1 - cos^2) / (5 + cos^2)``, with
    ``n = n'`` for an estimation chain and ``n`` = robots per chain for the formation (Theorem 5
    uses Theorem 1's condition; the paper states none for sigma = 2 and says the proof is similar,
    so Theorem 3's form is used).

    Examples
    --------
    >>> round(paper_bound(19, 1), 6)
    0.012088
    """
    c2 = math.cos(math.pi / (n + 1)) ** 2
    if sigma == 1:
        return (1.0 - c2) / (3.0 - c2)
    if sigma == 2:
        return (1.0 - c2) / (5.0 + c2)
    raise ValueError(f"sigma must be 1 or 2, got {sigma!r}")


def _search_modes(c: np.ndarray, limit: int = 300) -> np.ndarray:
    """A subset of modes for grid searches of very long chains (extremes kept, middle sampled)."""
    if c.size <= limit:
        return c
    cs = np.sort(c)
    k = limit // 3
    middle = cs[np.linspace(k, cs.size - k - 1, limit - 2 * k).astype(int)]
    return np.concatenate([cs[:k], middle, cs[-k:]])


def best_delta(c, sigma: int, grid: int = 1500) -> tuple[float, float]:
    """The ``delta`` in the stable range that minimizes the spectral radius, and that radius.

    A grid over the stable range, refined by golden-section search around the best grid point;
    the returned radius is evaluated on all modes.

    Examples
    --------
    >>> d, r = best_delta(path_modes(1), 1)
    >>> round(d, 4), round(r, 4)
    (0.25, 0.5)
    """
    c = np.asarray(c, dtype=float)
    if c.size == 0:
        return math.nan, 0.0
    hi = min(max_stable_delta(c, sigma), 2.0)
    cs = _search_modes(c)
    deltas = np.linspace(0.0, hi, grid + 1)[1:-1]
    if sigma == 1:
        radii = mode_radii(cs[None, :], deltas[:, None], 1).max(axis=1)
    else:
        radii = np.array([mode_radii(cs, float(d), 2).max() for d in deltas])
    i = int(np.argmin(radii))
    lo_d = deltas[i - 1] if i > 0 else deltas[i] / 2.0
    hi_d = deltas[i + 1] if i + 1 < deltas.size else (deltas[i] + hi) / 2.0

    def f(d: float) -> float:
        return spectral_radius(c, d, sigma)

    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo_d, hi_d
    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(80):
        if f1 <= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = f(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = f(x2)
    d = (a + b) / 2.0
    candidates = [(f(d), d), (float(radii[i]), float(deltas[i]))]
    r, d = min(candidates)
    return float(d), float(r)


def predicted_steps(rho: float, reduction: float) -> float | None:
    """Steps for a transient decaying like ``rho**k`` to shrink by the factor ``reduction``.

    ``None`` when the dynamics are not stable; 0 when there is nothing to decay.

    Examples
    --------
    >>> predicted_steps(0.5, 1e-3)
    10
    """
    if not rho < 1.0:
        return None
    if rho <= 0.0 or reduction >= 1.0:
        return 0
    return int(math.ceil(math.log(reduction) / math.log(rho)))


# ---------------------------------------------------------------------------------------------
# Assembled matrices (paper units: alpha and dt separately), for checks against eigvals.


def _a21_a22(n: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.eye(n, k=1) + np.eye(n, k=-1)
    return -np.eye(n) + 0.5 * t, 0.5 * t


def _assemble(a21: np.ndarray, a22: np.ndarray, alpha: float, dt: float, sigma: int) -> np.ndarray:
    n = a21.shape[0]
    eye, zero = np.eye(n), np.zeros((n, n))
    if sigma == 1:
        return np.block([[eye, dt * eye], [alpha * a21, a22]])
    if sigma == 2:
        return np.block([[eye, zero, dt * eye], [zero, zero, eye], [alpha * a21, a22, zero]])
    raise ValueError(f"sigma must be 1 or 2, got {sigma!r}")


def estimation_matrix(nprime: int, alpha: float, dt: float, sigma: int) -> np.ndarray:
    """The paper's ``A`` (2n' x 2n', sigma = 1) or ``A_r`` (3n' x 3n', sigma = 2).

    Examples
    --------
    >>> estimation_matrix(2, 0.5, 0.01, 1).shape
    (4, 4)
    """
    a21, a22 = _a21_a22(nprime)
    return _assemble(a21, a22, alpha, dt, sigma)


def formation_matrix(n_chain: int, alpha: float, dt: float, sigma: int) -> np.ndarray:
    """The formation chain matrix ``A_f``: ``N - 1`` non-vertex robots then the vertex robot,
    which follows its predecessor (``alpha (q_{i-1} - q_i)`` and ``v_{i-1}``).

    Examples
    --------
    >>> formation_matrix(3, 0.5, 0.05, 2).shape
    (9, 9)
    """
    a21, a22 = _a21_a22(n_chain)
    a21[-1, :] = 0.0
    a22[-1, :] = 0.0
    a21[-1, -1] = -1.0
    if n_chain > 1:
        a21[-1, -2] = 1.0
        a22[-1, -2] = 1.0
    return _assemble(a21, a22, alpha, dt, sigma)


def _ring_a21_a22(n: int, vertices) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity coefficients of the formation law (22), robot by robot, over the
    ``n - 1`` moving robots (the anchor ``s_0`` left out)."""
    vertices = [int(s) for s in vertices]
    s0 = vertices[0]
    moving = [i for i in range(n) if i != s0]
    pos = {r: k for k, r in enumerate(moving)}
    m = len(moving)
    a21 = np.zeros((m, m))
    a22 = np.zeros((m, m))
    vset = set(vertices[1:])
    for i in moving:
        r = pos[i]
        p, x = (i - 1) % n, (i + 1) % n
        if i in vset:
            a21[r, r] -= 1.0
            if p in pos:
                a21[r, pos[p]] += 1.0
                a22[r, pos[p]] += 1.0
        else:
            a21[r, r] -= 1.0
            for nb in (p, x):
                if nb in pos:
                    a21[r, pos[nb]] += 0.5
                    a22[r, pos[nb]] += 0.5
    return a21, a22


def ring_formation_matrix(n: int, vertices, alpha: float, dt: float, sigma: int) -> np.ndarray:
    """Linear part of the formation dynamics of the whole ring (one coordinate), anchor excluded.

    Rows follow the law (22) robot by robot; the anchor ``s_0`` is a constant input and is left
    out, so the matrix acts on the ``n - 1`` moving robots.

    Examples
    --------
    >>> ring_formation_matrix(7, [0, 2, 5], 0.3, 0.2, 1).shape
    (12, 12)
    """
    a21, a22 = _ring_a21_a22(n, vertices)
    return _assemble(a21, a22, alpha, dt, sigma)


# ---------------------------------------------------------------------------------------------
# The ``fast`` formation law (beyond the paper, ``laws.fast_midpoint_law``): heavy-ball steps on
# positions predicted one interval ahead. Its linear part is the paper's position coupling
# ``A`` (the rows of (22) without the velocity terms) with gain ``g``: in the state
# ``(q(k), v(k))``, ``q(k+1) = q(k) + dt v(k)`` and ``v(k+1) = beta v(k) + g A (q(k) + dt v(k))``.
# ``A``'s eigenvalues are ``c_j - 1`` with the chains' modes ``c_j`` (formation_modes,
# last_chain_modes), so with ``delta = g dt`` and ``mu = 1 - c`` each mode contributes the roots
# of ``z^2 - (1 + beta - delta mu) z + beta``. By Jury's criterion that is Schur-stable iff
# ``|beta| < 1`` and ``0 < delta mu < 2 (1 + beta)``, so the largest stable ``delta`` is
# ``2 (1 + beta) / mu_max``. Polyak's choice ``delta = 4 / (sqrt(mu_max) + sqrt(mu_min))^2``,
# ``beta = ((sqrt(mu_max) - sqrt(mu_min)) / (sqrt(mu_max) + sqrt(mu_min)))^2`` gives every mode
# the radius ``sqrt(beta)``, the smallest a common (delta, beta) can give.


def fast_mode_radii(c, delta: float, beta: float) -> np.ndarray:
    """Largest root magnitude of ``z^2 - (1 + beta - delta (1 - c)) z + beta`` for each mode.

    Examples
    --------
    >>> fast_mode_radii(np.array([0.0]), 1.0, 0.25).round(12)
    array([0.5])
    """
    c = np.asarray(c, dtype=float)
    if c.size == 0:
        return np.zeros(0)
    b = -(1.0 + beta - delta * (1.0 - c))
    disc = np.sqrt((b * b - 4.0 * beta).astype(complex))
    return np.maximum(np.abs((-b + disc) / 2.0), np.abs((-b - disc) / 2.0))


def fast_spectral_radius(c, delta: float, beta: float) -> float:
    """Spectral radius of a chain under the fast law (0 for a chain with no modes).

    Examples
    --------
    >>> round(fast_spectral_radius(formation_modes(20), *fast_best_gains(20)[:2]), 6)
    0.924391
    """
    r = fast_mode_radii(c, delta, beta)
    return float(r.max()) if r.size else 0.0


def fast_max_stable_delta(c, beta: float) -> float:
    """Largest stable ``delta = gain * dt`` of the fast law for these modes (exact, Jury):
    ``2 (1 + beta) / (1 - min c)``; 0 when ``beta`` is outside ``[0, 1)``.

    Examples
    --------
    >>> round(fast_max_stable_delta(formation_modes(20), 0.5), 6)
    1.502316
    """
    c = np.asarray(c, dtype=float)
    if not 0.0 <= beta < 1.0:
        return 0.0
    if c.size == 0:
        return math.inf
    return float(2.0 * (1.0 + beta) / (1.0 - c.min()))


def fast_best_gains(n_chain: int) -> tuple[float, float, float]:
    """Polyak's ``(delta, beta)`` for the formation chain of ``n_chain`` robots, and the
    spectral radius they give, ``sqrt(beta)`` (a ring uses its longest chain's: every shorter
    chain's modes lie inside that range).

    Examples
    --------
    >>> [round(x, 4) for x in fast_best_gains(20)]
    [1.8545, 0.8545, 0.9244]
    """
    c = formation_modes(n_chain)
    mu_min, mu_max = 1.0 - c.max(), 1.0 - c.min()
    a, b = math.sqrt(mu_max), math.sqrt(mu_min)
    delta = 4.0 / (a + b) ** 2
    beta = ((a - b) / (a + b)) ** 2
    return delta, beta, math.sqrt(beta)


def _fast_assemble(a21: np.ndarray, gain: float, beta: float, dt: float) -> np.ndarray:
    eye = np.eye(a21.shape[0])
    return np.block([[eye, dt * eye], [gain * a21, beta * eye + gain * dt * a21]])


def fast_formation_matrix(n_chain: int, gain: float, dt: float, beta: float) -> np.ndarray:
    """The fast law's chain matrix in ``(q, v)`` (2N x 2N): ``N - 1`` non-vertex robots then
    the vertex robot, which follows its predecessor.

    Examples
    --------
    >>> M = fast_formation_matrix(20, 1.8545 / 0.05, 0.05, 0.8545)
    >>> round(float(np.abs(np.linalg.eigvals(M)).max()), 4)
    0.9244
    """
    a21, _ = _a21_a22(n_chain)
    a21[-1, :] = 0.0
    a21[-1, -1] = -1.0
    if n_chain > 1:
        a21[-1, -2] = 1.0
    return _fast_assemble(a21, gain, beta, dt)


def ring_fast_matrix(n: int, vertices, gain: float, dt: float, beta: float) -> np.ndarray:
    """The fast law's matrix for the whole ring in ``(q, v)``, anchor excluded.

    Examples
    --------
    >>> ring_fast_matrix(7, [0, 2, 5], 1.0, 0.2, 0.5).shape
    (12, 12)
    """
    a21, _ = _ring_a21_a22(n, vertices)
    return _fast_assemble(a21, gain, beta, dt)


def transient_peak(M: np.ndarray, steps: int) -> tuple[float, int]:
    """``max_k ||M^k||_2`` over ``k = 0..steps`` and the ``k`` where it is reached: how far
    the linear dynamics can amplify a start before they decay (a bound on the transient
    growth of every trajectory: ``|x(k)| <= peak |x(0)|``).

    Examples
    --------
    >>> transient_peak(np.array([[0.5, 1.0], [0.0, 0.5]]), 20)[0] > 1.0
    True
    """
    P = np.eye(M.shape[0])
    best, at = 1.0, 0
    for k in range(1, int(steps) + 1):
        P = P @ M
        v = float(np.linalg.norm(P, 2))
        if v > best:
            best, at = v, k
    return best, at
