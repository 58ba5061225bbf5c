"""The fused kernels' per-robot pieces, shared by the small-ring kernels (``sim.fused``) and the
long-ring ones (``sim.fused_long``): the laws of ``model.laws`` compiled for scalars (``mid``,
``ver``, ``move``), the midpoint law and the move over a stretch of one coordinate (``_line``),
the special robots' fix-up after a sweep (``_fix``: the vertex law, holding still, an
estimator's predecessor hearing the excitation, ``_heard``), and what a step's records are
made of (``_errors``: vertex errors and speeds; ``_ratio_row``: the measured ratios).

Examples
--------
>>> KIND_VERTEX, KIND_HOLD, KIND_EXCITED
(0, 1, 2)
"""

from __future__ import annotations

import numpy as np

from ..model import laws

try:  # pragma: no cover - depends on the environment
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["KIND_VERTEX", "KIND_HOLD", "KIND_EXCITED"]

#: The special robots' kinds, fixed up after the sweep.
KIND_VERTEX, KIND_HOLD, KIND_EXCITED = 0, 1, 2

if numba is not None:  # pragma: no branch
    njit, uint64 = numba.njit, numba.uint64
    # the laws themselves, compiled for scalars
    mid = njit(inline="always", cache=True)(laws.midpoint_law)
    ver = njit(inline="always", cache=True)(laws.vertex_law)
    move = njit(inline="always", cache=True)(laws.move)

    @njit(inline="always", cache=True)
    def _line(q, v, s, qo, vo, lo, hi, alpha, dt):
        """The midpoint law and the move for robots ``lo .. hi - 1`` of one coordinate's
        buffers (neighbours' velocities from ``s``). Unsigned indices: no wrap-around test
        per access, so the loop vectorizes."""
        one = uint64(1)
        for i in range(uint64(lo), uint64(hi)):
            vo[i] = mid(q[i], q[i - one], q[i + one], s[i - one], s[i + one], alpha)
            qo[i] = move(q[i], v[i], dt)

    @njit(inline="always", cache=True)
    def _heard(exc, sigma, k, b, d, j):
        """The virtual velocity an estimator's predecessor hears at step ``k`` of a call:
        ``exc[0]`` is the virtual velocity at the call's first instant, ``exc[1]`` the one
        before it; it alternates every step (negation is exact), and sigma = 2 hears it one
        instant late."""
        if sigma == 2:
            if k == 0:
                return exc[1, b, d, j]
            k -= 1
        return exc[0, b, d, j] if k % 2 == 0 else -exc[0, b, d, j]

    @njit(inline="always", cache=True)
    def _fix(q, s, vo, base, lo, hi, period, x0, x1, loc, ent, kind, idx, par, exc, k, b, d,
             alpha, sigma):
        """Special robots ``ent[x0 .. x1 - 1]`` at indices ``loc[..]`` of a stretch of
        ``period`` robots starting at buffer index ``base``, those in ``lo .. hi - 1`` (run
        ``b``): the vertex law (offset ``par[d, idx]``), holding still, or the midpoint law
        with the successor's velocity replaced by the excitation it hears at step ``k``
        (``_heard``)."""
        for x in range(x0, x1):
            r0 = loc[x]
            if r0 < lo or r0 >= hi:
                continue
            e = ent[x]
            rp = r0 - 1 if r0 > 0 else period - 1
            rn = r0 + 1 if r0 + 1 < period else 0
            kd = kind[e]
            j = idx[e]
            i, ip = base + r0, base + rp
            if kd == KIND_VERTEX:
                vo[i] = ver(q[i], q[ip], s[ip], par[d, j], alpha)
            elif kd == KIND_HOLD:
                vo[i] = 0.0
            else:
                vo[i] = mid(q[i], q[ip], q[base + rn], s[ip], _heard(exc, sigma, k, b, d, j),
                            alpha)

    @njit(inline="always", cache=True)
    def _errors(qx, qy, vx, vy, base, stride, at, r_star, tolerance, err, vsp, row, b,
                store):
        """Run ``b``'s vertex errors ``|q_j - q_{j+1} - r*_j|`` at one step, the vertex robots
        at ``base + at[j] * stride`` of ``qx``, ``qy``; with ``store``, they and the vertex
        speeds go
        to ``err[row, b]``, ``vsp[row, b]``. True when an error is not below ``tolerance``
        (NaN is not below it either)."""
        P = at.shape[0]
        bad = False
        for j in range(P):
            a_ = base + at[j] * stride
            c_ = base + at[j + 1 if j + 1 < P else 0] * stride
            ex = qx[a_] - qx[c_] - r_star[j, 0]
            ey = qy[a_] - qy[c_] - r_star[j, 1]
            e = np.sqrt(ex * ex + ey * ey)
            if not e < tolerance:
                bad = True
            if store:
                err[row, b, j] = e
                vsp[row, b, j] = np.sqrt(vx[a_] ** 2 + vy[a_] ** 2)
        return bad

    @njit(inline="always", cache=True)
    def _ratio_row(vx, vy, base, stride, at, virt, ratio, k, b):
        """What each estimating vertex robot of run ``b`` measures at step ``k``:
        ``|v_pred| / |v_virtual|``, the predecessors at ``base + at[j] * stride`` of ``vx``,
        ``vy``."""
        for j in range(at.shape[0]):
            a_ = base + at[j] * stride
            den = np.sqrt(virt[b, 0, j] ** 2 + virt[b, 1, j] ** 2)
            ratio[k, b, j] = np.sqrt(vx[a_] ** 2 + vy[a_] ** 2) / den
