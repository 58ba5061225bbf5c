"""Fused kernels (numba, optional extra ``fast``): the same laws, compiled, one pass per step.

The per-robot laws of ``laws`` are compiled as they are (``numba.njit(laws.midpoint_law)``,
...) and called robot by robot inside a parallel loop over the ring (and the batch), so the
kernels cannot drift from the reference NumPy engine: they run the same arithmetic in the same
order, and the tests check equality to 1e-12.

The kernels only move robots. Recording, the stopping rule and the phase switch stay in
``engine``, which runs the kernels in chunks of steps.

Examples
--------
>>> available() in (True, False)
True
"""

from __future__ import annotations

import numpy as np

from . import laws

__all__ = ["available", "estimation_steps", "formation_steps", "to_soa", "from_soa"]

try:  # pragma: no cover - depends on the environment
    import numba

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    _HAVE_NUMBA = False


def available() -> bool:
    """Whether numba is installed (``pip install 'polyformation[fast]'``).

    Examples
    --------
    >>> isinstance(available(), bool)
    True
    """
    return _HAVE_NUMBA


if _HAVE_NUMBA:  # pragma: no branch
    njit, prange = numba.njit, numba.prange
    # the laws themselves, compiled for scalars
    mid = njit(inline="always", cache=True)(laws.midpoint_law)
    ver = njit(inline="always", cache=True)(laws.vertex_law)
    move = njit(inline="always", cache=True)(laws.move)

    @njit(parallel=True, cache=True)
    def _interior(q, v, vs, qn, vn, alpha, dt, chunks):
        B, n = q.shape[0], q.shape[2]
        size = (n + chunks - 1) // chunks
        for c in prange(B * 2 * chunks):
            b = c // (2 * chunks)
            r = c - b * 2 * chunks
            d = r // chunks
            h = r - d * chunks
            a = max(h * size, 1)
            z = min((h + 1) * size, n - 1)
            qq, vv, ss, qo, vo = q[b, d], v[b, d], vs[b, d], qn[b, d], vn[b, d]
            for i in range(a, z):
                vo[i] = mid(qq[i], qq[i - 1], qq[i + 1], ss[i - 1], ss[i + 1], alpha)
                qo[i] = move(qq[i], vv[i], dt)

    @njit(cache=True)
    def _sweep(q, v, vs, qn, vn, alpha, dt, chunks):
        """Every robot by the midpoint law (neighbours' velocities from ``vs``), every robot
        moved; SoA arrays (B, 2, n), double-buffered; the interior in parallel, free of
        branches, the two ends of the ring (wrap-around) after it."""
        _interior(q, v, vs, qn, vn, alpha, dt, chunks)
        _ends(q, v, vs, qn, vn, alpha, dt)

    @njit(parallel=True, cache=True)
    def _ends(q, v, vs, qn, vn, alpha, dt):
        """The two wrap-around robots of every run and coordinate."""
        B, n = q.shape[0], q.shape[2]
        last = n - 1
        nxt = 1 % n
        for c in prange(B * 2):
            b = c // 2
            d = c - 2 * b
            vn[b, d, 0] = mid(q[b, d, 0], q[b, d, last], q[b, d, nxt], vs[b, d, last],
                              vs[b, d, nxt], alpha)
            qn[b, d, 0] = move(q[b, d, 0], v[b, d, 0], dt)
            if n > 1:
                vn[b, d, last] = mid(q[b, d, last], q[b, d, last - 1], q[b, d, 0],
                                     vs[b, d, last - 1], vs[b, d, 0], alpha)
                qn[b, d, last] = move(q[b, d, last], v[b, d, last], dt)

    @njit(parallel=True, cache=True)
    def _vertex_fix(q, vs, vn, movers, anchor, lstar, alpha):
        """Vertex robots by the vertex law, the anchor still, for every run and coordinate."""
        B, n = q.shape[0], q.shape[2]
        for c in prange(B * 2):
            b = c // 2
            d = c - 2 * b
            for j in range(movers.shape[0]):
                i = movers[j]
                ip = i - 1 if i > 0 else n - 1
                vn[b, d, i] = ver(q[b, d, i], q[b, d, ip], vs[b, d, ip], lstar[d, j], alpha)
            vn[b, d, anchor] = 0.0

    @njit(parallel=True, cache=True)
    def _vertex_errors(q, v, s_idx, s_next, r_star, err, vsp):
        """Each run's vertex errors and vertex speeds."""
        B = q.shape[0]
        m = s_idx.shape[0]
        for b in prange(B):
            for j in range(m):
                a, c2 = s_idx[j], s_next[j]
                ex = q[b, 0, a] - q[b, 0, c2] - r_star[j, 0]
                ey = q[b, 1, a] - q[b, 1, c2] - r_star[j, 1]
                err[b, j] = np.sqrt(ex * ex + ey * ey)
                vsp[b, j] = np.sqrt(v[b, 0, a] ** 2 + v[b, 1, a] ** 2)

    @njit(cache=True, inline="always")
    def _rotate(q, v, vo, qn, vn):
        """Double buffering: the new state becomes the current one, the current velocities
        the previous ones, and the freed buffers the next outputs (no copies)."""
        return qn, vn, v, q, vo

    @njit(cache=True)
    def estimation_kernel(q, v, vo, qn, vn, virt, old_virt, vidx, pred_idx, pred_slot_next,
                          alpha, dt, sigma, steps, chunks, ratio_out):
        # q, v, vo (velocities one instant earlier): (B, 2, n); virt, old_virt: (B, 2, m).
        # Chain j is estimated by vertex robot vidx[j]; its predecessor pred_idx[j] hears the
        # virtual velocity from it. pred_slot_next[j] is the predecessor's own predecessor.
        B, n = q.shape[0], q.shape[2]
        m = vidx.shape[0]
        for k in range(steps):
            vs = v if sigma == 1 else vo
            _sweep(q, v, vs, qn, vn, alpha, dt, chunks)
            for b in range(B):
                for d in range(2):
                    for j in range(m):
                        p = pred_idx[j]
                        if vidx[j] != p:  # a non-vertex predecessor hears the excitation
                            pp = pred_slot_next[j]
                            x = vidx[j]
                            w = virt[b, d, j] if sigma == 1 else old_virt[b, d, j]
                            u = v[b, d, pp] if sigma == 1 else vo[b, d, pp]
                            vn[b, d, p] = mid(q[b, d, p], q[b, d, pp], q[b, d, x], u, w, alpha)
                    for j in range(m):  # vertex robots hold still
                        vn[b, d, vidx[j]] = 0.0
            q, v, vo, qn, vn = _rotate(q, v, vo, qn, vn)
            for b in range(B):
                for j in range(m):
                    for d in range(2):
                        old_virt[b, d, j] = virt[b, d, j]
                        virt[b, d, j] = -virt[b, d, j]
                    p = pred_idx[j]
                    num = np.sqrt(v[b, 0, p] ** 2 + v[b, 1, p] ** 2)
                    den = np.sqrt(virt[b, 0, j] ** 2 + virt[b, 1, j] ** 2)
                    ratio_out[k, b, j] = num / den
        return q, v, vo, qn, vn

    @njit(cache=True)
    def formation_kernel(q, v, vo, qn, vn, movers, anchor, lstar, s_idx, s_next, r_star,
                         alpha, dt, sigma, steps, chunks, err_out, vspeed_out, maxspeed_out,
                         every_step):
        # movers: vertex robots s_1..s_{m-1} (vertex law); lstar: (2, len(movers))
        for k in range(steps):
            vs = v if sigma == 1 else vo
            _sweep(q, v, vs, qn, vn, alpha, dt, chunks)
            _vertex_fix(q, vs, vn, movers, anchor, lstar, alpha)
            q, v, vo, qn, vn = _rotate(q, v, vo, qn, vn)
            if every_step or k == steps - 1:  # the largest speed is a full pass: when asked
                _speeds(v, maxspeed_out[k], chunks)
            else:
                maxspeed_out[k, :] = np.nan
            _vertex_errors(q, v, s_idx, s_next, r_star, err_out[k], vspeed_out[k])
        return q, v, vo, qn, vn

    @njit(parallel=True, cache=True)
    def _speeds(v, out, chunks):
        B, n = v.shape[0], v.shape[2]
        size = (n + chunks - 1) // chunks
        part = np.zeros((B, chunks))
        for c in prange(B * chunks):
            b = c // chunks
            h = c - b * chunks
            best = 0.0
            vx, vy = v[b, 0], v[b, 1]
            for i in range(h * size, min(n, (h + 1) * size)):
                s2 = vx[i] * vx[i] + vy[i] * vy[i]
                if s2 > best:
                    best = s2
            part[b, h] = best
        for b in range(B):
            best = 0.0
            for h in range(chunks):
                if part[b, h] > best:
                    best = part[b, h]
            out[b] = np.sqrt(best)



def _build():
    if not _HAVE_NUMBA:  # pragma: no cover
        raise ImportError("the fused engine needs numba: pip install 'polyformation[fast]'")
    return {"estimation": estimation_kernel, "formation": formation_kernel}


def _chunks(B: int, n: int) -> int:
    """Chunks per ring and coordinate for the parallel sweep."""
    return int(max(1, min(64, n // 8192))) if B < 4 else 1


def to_soa(x: np.ndarray) -> np.ndarray:
    """Swap the last two axes into a contiguous copy: ``(B, n, 2)`` to the kernels' layout
    ``(B, 2, n)``; the same call (``from_soa``) goes back.

    Examples
    --------
    >>> to_soa(np.zeros((1, 5, 2))).shape
    (1, 2, 5)
    >>> from_soa(np.zeros((1, 2, 5))).shape
    (1, 5, 2)
    """
    return np.ascontiguousarray(np.swapaxes(x, -1, -2))


from_soa = to_soa


def estimation_steps(state: dict, consts: dict, steps: int) -> np.ndarray:
    """Advance the estimation state (SoA arrays) ``steps`` steps; returns the measured ratios
    ``(steps, B, m)`` of instants ``k0 + 1 .. k0 + steps`` (``k0`` the state's instant).

    Examples
    --------
    A ring of 4 robots with vertex robots 0 and 3: the estimator's predecessor first answers
    with half the excitation (the midpoint law averages its neighbours' velocities).

    >>> z = np.zeros((1, 2, 4))
    >>> st = {"q": z.copy(), "v": z.copy(), "vo": z.copy(), "qn": z.copy(), "vn": z.copy(),
    ...       "virt": np.array([[[1.0, 1.0], [0.0, 0.0]]]), "old_virt": np.zeros((1, 2, 2))}
    >>> c = {"vidx": np.array([3, 0]), "pred_idx": np.array([2, 3]),
    ...      "pred_pred": np.array([1, 2]), "alpha": 0.5, "dt": 0.01, "sigma": 1}
    >>> estimation_steps(st, c, 2)[:, 0, 0].tolist()
    [0.5, 0.5]
    """
    k = _build()["estimation"]
    B, n = state["q"].shape[0], state["q"].shape[2]
    m = state["virt"].shape[2]
    out = np.empty((steps, B, m))
    res = k(state["q"], state["v"], state["vo"], state["qn"], state["vn"], state["virt"],
            state["old_virt"], consts["vidx"], consts["pred_idx"], consts["pred_pred"],
            consts["alpha"], consts["dt"], consts["sigma"], steps, _chunks(B, n), out)
    state["q"], state["v"], state["vo"], state["qn"], state["vn"] = res
    return out


def formation_steps(state: dict, consts: dict, steps: int, every_step: bool = True):
    """Advance the formation state (SoA arrays) ``steps`` steps; returns vertex errors, vertex
    speeds ``(steps, B, m)`` and the largest speed ``(steps, B)`` of instants ``k0+1 ..``
    (the largest speed only at the last of them unless ``every_step``).

    Examples
    --------
    Three robots, all vertex robots, already on the triangle: nothing moves.

    >>> q = np.array([[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    >>> z = np.zeros_like(q)
    >>> st = {"q": q.copy(), "v": z.copy(), "vo": z.copy(), "qn": z.copy(), "vn": z.copy()}
    >>> r_star = np.array([[-1.0, 0.0], [1.0, -1.0], [0.0, 1.0]])
    >>> c = {"s_idx": np.array([0, 1, 2]), "s_next": np.array([1, 2, 0]),
    ...      "movers": np.array([1, 2]), "anchor": 0,
    ...      "lstar": np.ascontiguousarray(r_star[:2].T), "r_star": r_star, "alpha": 0.5,
    ...      "dt": 0.1, "sigma": 1}
    >>> err, vs, ms = formation_steps(st, c, 3)
    >>> float(err.max()), float(ms.max())
    (0.0, 0.0)
    """
    k = _build()["formation"]
    B, n = state["q"].shape[0], state["q"].shape[2]
    m = consts["s_idx"].shape[0]
    err = np.empty((steps, B, m))
    vs = np.empty((steps, B, m))
    ms = np.empty((steps, B))
    res = k(state["q"], state["v"], state["vo"], state["qn"], state["vn"], consts["movers"],
            consts["anchor"], consts["lstar"], consts["s_idx"], consts["s_next"],
            consts["r_star"], consts["alpha"], consts["dt"], consts["sigma"], steps,
            _chunks(B, n), err, vs, ms, every_step)
    state["q"], state["v"], state["vo"], state["qn"], state["vn"] = res
    return err, vs, ms
