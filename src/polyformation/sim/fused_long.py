"""The fused kernels for long rings (``sim.fused`` steps them; numba): the ring cut into chunks
of about ``fused.CHUNK_ROBOTS`` robots, each copied with ``BLOCK_STEPS`` robots of halo on
either side into a small buffer (``_gather``, ``_tables``: which special and probed robots
each chunk holds), stepped there ``BLOCK_STEPS`` times and written back (``_blocks``); the
probed robots are recorded at every step, and a phase's outputs are made from those records
(``_vertex_errors``, ``_ratios``, ``_speeds``).

Examples
--------
>>> from polyformation.sim import fused
>>> fused.layout(1_000_000)
(1117, 64)
"""

from __future__ import annotations

import numpy as np

from .fused_core import numba

if numba is not None:  # pragma: no branch
    from .fused_core import _errors, _fix, _line, _ratio_row

    njit, prange = numba.njit, numba.prange

    @njit(inline="always", cache=True)
    def _start(h, n, H):
        return (h * n) // H

    @njit(inline="always", cache=True)
    def _owner(g, n, H):
        """The chunk that owns robot ``g``."""
        return ((g + 1) * H + n - 1) // n - 1

    @njit(cache=True)
    def _group(H, key, x, y):
        """Pairs ``(x, y)`` grouped by chunk ``key`` (CSR): ``ptr, xs, ys``."""
        cnt = np.zeros(H + 1, np.int64)
        for c in range(key.shape[0]):
            cnt[key[c] + 1] += 1
        ptr = np.cumsum(cnt)
        fill = ptr[:-1].copy()
        xs = np.empty(key.shape[0], np.int64)
        ys = np.empty(key.shape[0], np.int64)
        for c in range(key.shape[0]):
            h = key[c]
            xs[fill[h]], ys[fill[h]] = x[c], y[c]
            fill[h] += 1
        return ptr, xs, ys

    @njit(cache=True)
    def _tables(n, H, T, special, probe):
        """Per chunk (CSR): the special robots in its extended stretch (buffer index, entry),
        and the probes it owns (buffer index, probe)."""
        E, P = special.shape[0], probe.shape[0]
        sp_h = np.empty(3 * E, np.int64)
        sp_l = np.empty(3 * E, np.int64)
        sp_e = np.empty(3 * E, np.int64)
        c = 0
        for e in range(E):
            g = special[e]
            h0 = _owner(g, n, H)
            for dh in range(-1, 2):
                h = (h0 + dh) % H
                a, z = _start(h, n, H), _start(h + 1, n, H)
                i = (g - (a - T)) % n
                if i < z - a + 2 * T:
                    sp_h[c], sp_l[c], sp_e[c] = h, i, e
                    c += 1
        sp_ptr, sp_loc, sp_ent = _group(H, sp_h[:c], sp_l[:c], sp_e[:c])
        own = np.empty(P, np.int64)
        at = np.empty(P, np.int64)
        for p in range(P):
            own[p] = _owner(probe[p], n, H)
            at[p] = probe[p] - _start(own[p], n, H) + T
        pr_ptr, pr_loc, pr_idx = _group(H, own, at, np.arange(P))
        return sp_ptr, sp_loc, sp_ent, pr_ptr, pr_loc, pr_idx

    @njit(parallel=True, cache=True)
    def _gather(q, v, vo, halo, H, T):
        """Every chunk's halos, taken before any chunk writes."""
        B, n = q.shape[0], q.shape[2]
        for task in prange(B * H):
            b = task // H
            h = task - b * H
            a, z = _start(h, n, H), _start(h + 1, n, H)
            for d in range(2):
                for i in range(T):
                    g = (a - T + i) % n
                    halo[task, 0, 0, d, i] = q[b, d, g]
                    halo[task, 0, 1, d, i] = v[b, d, g]
                    halo[task, 0, 2, d, i] = vo[b, d, g]
                    g = (z + i) % n
                    halo[task, 1, 0, d, i] = q[b, d, g]
                    halo[task, 1, 1, d, i] = v[b, d, g]
                    halo[task, 1, 2, d, i] = vo[b, d, g]

    @njit(parallel=True, cache=True)
    def _blocks(q, v, vo, halo, H, T, k0, sigma, alpha, dt, tables, kind, idx, par, exc,
                rec, ms, need_ms, joint):
        """Long rings: ``T`` steps of every chunk (and coordinate) in its local buffer."""
        sp_ptr, sp_loc, sp_ent, pr_ptr, pr_loc, pr_idx = tables
        B, n = q.shape[0], q.shape[2]
        nd = 2 if joint else 1
        for task in prange(B * H * (2 // nd)):
            bh = task // (2 // nd)
            d0 = (task - bh * (2 // nd)) * (2 - nd)
            b = bh // H
            h = bh - b * H
            a, z = _start(h, n, H), _start(h + 1, n, H)
            L = z - a + 2 * T
            buf = np.empty((nd, 5, L))
            for dd in range(nd):
                d = d0 + dd
                for i in range(T):
                    buf[dd, 0, i] = halo[bh, 0, 0, d, i]
                    buf[dd, 1, i] = halo[bh, 0, 1, d, i]
                    buf[dd, 2, i] = halo[bh, 0, 2, d, i]
                    buf[dd, 0, L - T + i] = halo[bh, 1, 0, d, i]
                    buf[dd, 1, L - T + i] = halo[bh, 1, 1, d, i]
                    buf[dd, 2, L - T + i] = halo[bh, 1, 2, d, i]
                for i in range(a, z):
                    buf[dd, 0, i - a + T] = q[b, d, i]
                    buf[dd, 1, i - a + T] = v[b, d, i]
                    buf[dd, 2, i - a + T] = vo[b, d, i]
            iq, iv, iw, iqn, ivn = 0, 1, 2, 3, 4
            for t in range(T):
                lo, hi = t + 1, L - t - 1
                for dd in range(nd):
                    d = d0 + dd
                    lq, lv, lqn, lvn = buf[dd, iq], buf[dd, iv], buf[dd, iqn], buf[dd, ivn]
                    s = lv if sigma == 1 else buf[dd, iw]
                    _line(lq, lv, s, lqn, lvn, lo, hi, alpha, dt)
                    _fix(lq, s, lvn, 0, lo, hi, L, sp_ptr[h], sp_ptr[h + 1], sp_loc, sp_ent,
                         kind, idx, par, exc, k0 + t, b, d, alpha, sigma)
                iq, iv, iw, iqn, ivn = iqn, ivn, iv, iq, iw
                for dd in range(nd):
                    d = d0 + dd
                    for x in range(pr_ptr[h], pr_ptr[h + 1]):
                        rec[b, d, k0 + t, pr_idx[x]] = buf[dd, iq, pr_loc[x]]
                        rec[b, 2 + d, k0 + t, pr_idx[x]] = buf[dd, iv, pr_loc[x]]
                if joint and need_ms[k0 + t]:
                    best = 0.0
                    for i in range(T, L - T):
                        s2 = buf[0, iv, i] * buf[0, iv, i] + buf[1, iv, i] * buf[1, iv, i]
                        if s2 > best:
                            best = s2
                    ms[k0 + t, b, h] = best
            for dd in range(nd):
                d = d0 + dd
                for i in range(a, z):
                    q[b, d, i] = buf[dd, iq, i - a + T]
                    v[b, d, i] = buf[dd, iv, i - a + T]
                    vo[b, d, i] = buf[dd, iw, i - a + T]

    @njit(parallel=True, cache=True)
    def _speeds(v, out, chunks):
        """Each run's largest speed, in ``chunks`` parallel parts per run."""
        B, n = v.shape[0], v.shape[2]
        part = np.zeros((B, chunks))
        for c in prange(B * chunks):
            b = c // chunks
            h = c - b * chunks
            best = 0.0
            vx, vy = v[b, 0], v[b, 1]
            for i in range(_start(h, n, chunks), _start(h + 1, n, chunks)):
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

    @njit(parallel=True, cache=True)
    def _vertex_errors(rec, r_star, err, vsp, tolerance, last_bad):
        """Vertex errors ``|q_j - q_{j+1} - r*_j|`` and vertex speeds from the records: every
        step's if ``err`` has a row per step, else the last step's; ``last_bad[b]``: the last
        step at which some vertex error of run ``b`` was not below ``tolerance`` (-1: none)."""
        B, K, m = rec.shape[0], rec.shape[2], rec.shape[3]
        every = err.shape[0] == K
        at = np.arange(m)
        for b in prange(B):
            last_bad[b] = -1
            for k in range(K):
                if _errors(rec[b, 0, k], rec[b, 1, k], rec[b, 2, k], rec[b, 3, k], 0, 1, at,
                           r_star, tolerance, err, vsp, k if every else 0, b,
                           every or k == K - 1):
                    last_bad[b] = k

    @njit(parallel=True, cache=True)
    def _ratios(rec, virt, out):
        """What each estimating vertex robot measures: ``|v_pred| / |v_virtual|``."""
        B, K, m = rec.shape[0], rec.shape[2], rec.shape[3]
        at = np.arange(m)
        for b in prange(B):
            for k in range(K):
                _ratio_row(rec[b, 2, k], rec[b, 3, k], 0, 1, at, virt, out, k, b)
