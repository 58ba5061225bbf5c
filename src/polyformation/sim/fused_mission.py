"""The mission engine's compiled backend (numba, optional extra ``fast``): the robot program of
``robot.program``, compiled robot by robot, with the network (delay, loss, noise) and the
sensing in the same kernel, for a batch of rings, many instants per call.

The kernel does between two events exactly what ``robot.program`` does at each instant, in the
same order for each robot, with the laws of ``model.laws`` compiled as they are. Within a
stage no robot reads what another writes in it (every message is sent before any is read,
and every position read before any robot moves), so each stage runs the part every robot
has first and the vertex robots' own part (counting, the vertex law) after. The stopping
rule's windows come from ``StopRule.window`` (a table made before the call), and the
estimators' formulas are those of ``model.estimators`` written for one robot (``count_of``,
tested equal). Events, detected silences, records and the logging of estimates stay in
``sim.mission``, which calls the kernel in chunks that end at the next thing that needs
it.

Randomness is not NumPy's: each random number is a hash of (seed, instant, run, robot, stream)
(``uniform``), so a run does not depend on how the runs are spread over threads. A perturbed
run on this backend is therefore a different draw of the same model than on the NumPy
backend; without noise and loss the two give the same result (the tests compare them).

Examples
--------
>>> round(float(uniform(1, 2, 3, 4, 5)), 6) == round(float(uniform(1, 2, 3, 4, 5)), 6)
True
"""

from __future__ import annotations

import math

import numpy as np

from ..model import laws
from ..model.estimators import latest_f, latest_roots
from ..robot.compiled import law_functions
from . import fused

__all__ = ["available", "uniform", "normal", "count_of", "stop_rule_steps",
           "ruled_estimation_steps", "region_table", "region_of", "TRIGGERS",
           "STRATEGY_CODES"]

#: The reasons a count starts, as the kernel stores them.
TRIGGERS = ("start", "news", "leave", "join", "r_star", "vertices")
STRATEGY_CODES = {"latest": 0, "two-instant": 1, "two-instant-as-printed": 2}

# what ended a call
END, E_SET, COUNTS_DONE, SILENT, FORMED, FULL = range(6)

available = fused.available

numba = fused.numba
_GOLDEN = 0x9E3779B97F4A7C15


def _latest_constants(delta: float) -> tuple[float, float, float, float]:
    r1, r2 = latest_roots(delta)
    fb1 = (latest_f(1, delta) - r1) / (latest_f(1, delta) - r2)
    fb2 = (latest_f(2, delta) - r1) / (latest_f(2, delta) - r2)
    return r1, r2, fb1, math.log(fb2 / fb1)


def _count_of(ratio, strategy, delta, r1, r2, fb1, logc):
    """The real-valued count from a ratio, for one robot: ``estimators.estimate_count``."""
    if strategy == 0:
        f = 2.0 * ratio
        q = ((f - r1) / (f - r2)) / fb1
        if q > 0.0:
            return math.log(q) / logc + 1.0 + 1.0
        return math.nan
    y = ratio * (1.0 + delta / 2.0) if strategy == 1 else ratio * (1.0 - delta / 2.0)
    if 0.0 <= y < 1.0:
        return y / (1.0 - y) + 1.0
    return math.nan


def count_of(ratio: float, delta: float, strategy: str) -> float:
    """``estimators.estimate_count`` for one robot, as the kernel computes it.

    Examples
    --------
    >>> from polyformation.model.estimators import estimate_count
    >>> x = count_of(0.3, 0.005, "latest")
    >>> abs(x - float(estimate_count(0.3, 0.005, "latest"))) < 1e-12
    True
    """
    r1, r2, fb1, logc = _latest_constants(delta)
    f = _count_scalar if fused.available() else _count_of
    return float(f(float(ratio), STRATEGY_CODES[strategy], float(delta), r1, r2, fb1, logc))


_M64 = (1 << 64) - 1


def _fin_py(z: int) -> int:
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


def _base_py(seed: int, k: int, b: int) -> int:
    z = _fin_py((seed * _GOLDEN + 1) & _M64)
    z = _fin_py((z + k * _GOLDEN) & _M64)
    return _fin_py((z + b * _GOLDEN) & _M64)


def _zig_tables(layers: int = 128):
    """The ziggurat's tables (Marsaglia and Tsang, 2000) for the standard normal."""
    dn = tn = 3.442619855899
    vn = 9.91256303526217e-3
    m1 = 2.0 ** 31
    kn, wn, fn = np.zeros(layers, dtype=np.int64), np.zeros(layers), np.zeros(layers)
    q = vn / math.exp(-0.5 * dn * dn)
    kn[0], kn[1] = int((dn / q) * m1), 0
    wn[0], wn[-1] = q / m1, dn / m1
    fn[0], fn[-1] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(layers - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        kn[i + 1] = int((dn / tn) * m1)
        tn = dn
        fn[i] = math.exp(-0.5 * dn * dn)
        wn[i] = dn / m1
    return kn, wn, fn


_KN, _WN, _FN = _zig_tables()
_TAIL = 3.442619855899


def uniform(seed: int, k: int, b: int, i: int, stream: int) -> float:
    """The kernel's uniform number in [0, 1) for (seed, instant, run, robot, stream): the
    splitmix64 finaliser of a counter, so that every robot's draw at every instant is its
    own, whatever thread computes it.

    Examples
    --------
    >>> 0.0 <= uniform(0, 0, 0, 0, 0) < 1.0
    True
    """
    z = _fin_py((_base_py(seed, k, b) + (i * _STREAMS + stream + 1) * _GOLDEN) & _M64)
    return (z >> 11) * 2.0 ** -53


def normal(seed: int, k: int, b: int, i: int, stream: int) -> float:
    """The kernel's standard normal number for (seed, instant, run, robot, stream).

    Examples
    --------
    >>> x = [normal(0, k, 0, 0, 2) for k in range(2000)]
    >>> abs(float(np.mean(x))) < 0.1 and abs(float(np.std(x)) - 1.0) < 0.1
    True
    """
    if not fused.available():
        raise RuntimeError("the kernel's normal numbers need numba")
    base = np.uint64(_base(np.uint64(seed), np.uint64(k), np.uint64(b)))
    return float(_normal(base, np.uint64(i * _STREAMS + stream)))


#: Random numbers one robot may draw per instant (loss of each message, noise).
_STREAMS = 16
#: Runs stepped side by side by the mission kernel (robot i of each, adjacent in memory).
_W = 8
#: Instants whose probe speeds the in-kernel rule takes at once, chain by chain.
_T = 16


if fused.available():  # pragma: no branch
    njit, prange, u64 = numba.njit, numba.prange, numba.uint64
    _count_scalar = njit(cache=True, error_model="numpy")(_count_of)
    _mid = njit(inline="always", cache=True, error_model="numpy")(laws.midpoint_law)
    _move = njit(inline="always", cache=True, error_model="numpy")(laws.move)
    _count_in = njit(inline="always", cache=True, error_model="numpy")(_count_of)

    @njit(inline="always", cache=True, error_model="numpy")
    def _fin(z):
        z = (z ^ (z >> u64(30))) * u64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> u64(27))) * u64(0x94D049BB133111EB)
        return z ^ (z >> u64(31))

    @njit(inline="always", cache=True, error_model="numpy")
    def _base(seed, k, b):
        z = _fin(seed * u64(_GOLDEN) + u64(1))
        z = _fin(z + k * u64(_GOLDEN))
        return _fin(z + b * u64(_GOLDEN))

    @njit(inline="always", cache=True, error_model="numpy")
    def _draw(base, c):
        return _fin(base + (c + u64(1)) * u64(_GOLDEN))

    @njit(inline="always", cache=True, error_model="numpy")
    def _uni(base, c):
        return float(_draw(base, c) >> u64(11)) * (2.0 ** -53)

    @njit(inline="always", cache=True, error_model="numpy")
    def _zig_bits(h):
        """The ziggurat's draw from one hash: a signed 32-bit integer and a layer (0..127)."""
        return np.int64(h >> u64(32)) - np.int64(2147483648), np.int64(h & u64(127))

    @njit(cache=True, error_model="numpy")
    def _zig_slow(base, c, hz, iz):
        """The ziggurat's rare branch: the wedges and the tail."""
        kn, wn, fn = _KN, _WN, _FN
        extra = (c + u64(1)) * u64(0x632BE59BD9B4E019)
        t = u64(0)
        while True:
            x = hz * wn[iz]
            if iz == 0:
                while True:
                    x = -math.log(1.0 - _uni(base ^ extra, t)) / _TAIL
                    y = -math.log(1.0 - _uni(base ^ extra, t + u64(1)))
                    t += u64(2)
                    if y + y >= x * x:
                        break
                return _TAIL + x if hz > 0 else -_TAIL - x
            if fn[iz] + _uni(base ^ extra, t) * (fn[iz - 1] - fn[iz]) < math.exp(-0.5 * x * x):
                return x
            hz, iz = _zig_bits(_draw(base ^ extra, t + u64(1)))
            t += u64(2)
            if abs(hz) < kn[iz]:
                return hz * wn[iz]

    @njit(inline="always", cache=True, error_model="numpy")
    def _normal(base, c):
        """A standard normal number (ziggurat: one hash, a table look-up, a compare; the
        tables are compiled in as constants)."""
        kn, wn = _KN, _WN
        hz, iz = _zig_bits(_draw(base, c))
        v = hz * wn[iz]
        if not abs(hz) < kn[iz]:
            v = _zig_slow(base, c, hz, iz)
        return v

    @njit(inline="always", cache=True, error_model="numpy")
    def _restart(LI, LF, LV, i, w, k, why, exc_x, exc_y):
        LI[6, i, w] = -1      # nhat
        LI[7, i, w] = 0       # run
        LI[8, i, w] = k       # started
        LI[9, i, w] = 0       # samples
        LV[4, 0, i, w] = 0.0  # lockin
        LV[4, 1, i, w] = 0.0
        LV[1, 0, i, w] = exc_x  # virt
        LV[1, 1, i, w] = exc_y
        LI[10, i, w] = why    # trigger
        LF[i, w] = math.nan   # last_x

    @njit(inline="always", cache=True, error_model="numpy")
    def _in_band(x, band):
        """The integer a real-valued estimate ``x`` is within ``band`` of, ``-1`` if none (as
        ``estimators.stop_update`` decides it)."""
        if math.isfinite(x):
            near = np.int64(np.rint(x))
            if near >= 1 and abs(x - near) <= band:
                return near
        return np.int64(-1)

    @njit(inline="always", cache=True, error_model="numpy")
    def _window(windows, c):
        if c < 0 or c >= windows.size:
            return np.int64(9223372036854775807)
        return windows[c]

    @njit(inline="always", cache=True, error_model="numpy")
    def _rule_next(k, near, wrong, nh, rn, dn, lw, win, nw, min_window, keep_wrong,
                   settle_until_stop, ended):
        """``estimators.stop_update`` at instant ``k`` for one estimating robot, on numbers
        only (the callers load and store its arrays: helpers that take arrays cost two
        atomic reference counts per array and call, more than the rule itself). Its estimate
        is in band of ``near`` (``-1``: none) and ``wrong`` (rounds to another count than the
        truth); ``nh``, ``rn``, ``dn``, ``lw`` are its integer, run, whether it stopped and
        its last wrong instant; ``win`` the window of ``near`` from a table of ``nw``.
        Returns them updated, whether it stops at ``k``, and the count whose window is beyond
        the table (``-1``: none; then the caller keeps nothing and calls again)."""
        if wrong and keep_wrong and not (settle_until_stop == 1 and dn):
            lw = k
        if ended == 1:
            return nh, rn, dn, lw, False, np.int64(-1)
        r = np.int64(0)
        if near >= 1:
            r = rn + 1 if near == nh else np.int64(1)
        if near >= 1 and r >= max(min_window, 4 * near):
            if near >= nw:
                return near, r, dn, lw, False, near
            if r >= win and not dn:
                return near, r, True, lw, True, np.int64(-1)
        return near, r, dn, lw, False, np.int64(-1)

    @njit(cache=True, error_model="numpy")
    def _uniform_rows(bases, n, c_off, out, j):
        """``out[j, i, w]``: the uniform number of stream ``c_off`` of robot ``i`` of lane
        ``w`` (every robot's draw, whether or not it is used: the numbers are functions of
        the counter, so drawing more changes none)."""
        for i in range(n):
            c = u64(i * _STREAMS + c_off)
            for w in range(out.shape[2]):
                out[j, i, w] = _uni(bases[w], c)

    @njit(cache=True, error_model="numpy")
    def _normal_rows(bases, n, c_off, out, j, slow):
        """``out[j, i, w]``: ``_normal`` of stream ``c_off`` of robot ``i`` of lane ``w``:
        the ziggurat's common case for the whole row first (no branch), then its rare
        branch where it is needed."""
        kn, wn = _KN, _WN
        for i in range(n):
            c = u64(i * _STREAMS + c_off)
            for w in range(out.shape[2]):
                hz, iz = _zig_bits(_draw(bases[w], c))
                out[j, i, w] = hz * wn[iz]
                slow[i, w] = not abs(hz) < kn[iz]
        for i in range(n):
            for w in range(out.shape[2]):
                if slow[i, w]:
                    c = u64(i * _STREAMS + c_off)
                    hz, iz = _zig_bits(_draw(bases[w], c))
                    out[j, i, w] = _zig_slow(bases[w], c, hz, iz)

    @njit(cache=True, error_model="numpy")
    def _count(b, i, w, k, LI, LF, LV, LB, fp, ip, windows, fin_i, fin_f, nfin, log):
        """A counting vertex robot measures (demodulated, averaged), applies the stopping
        rule and ends its round when the estimate is final or the round's cap is reached
        (``log``: the round's end goes to run b's log); returns whether the round ended."""
        smoothing, est_cap = ip[3], ip[4]
        done = False
        if LB[2, i, w]:  # fresh
            d_ = k - LI[11, i, w] - LI[8, i, w]
            sign = 1.0 if (d_ & 1) == 0 else -1.0
            samples = LI[9, i, w] + 1
            LI[9, i, w] = samples
            wt = 1.0 / min(samples, smoothing)
            hx, hy = LV[5, 0, i, w] * sign, LV[5, 1, i, w] * sign
            LV[3, 0, i, w], LV[3, 1, i, w] = hx, hy
            lx = LV[4, 0, i, w] + wt * (hx - LV[4, 0, i, w])
            ly = LV[4, 1, i, w] + wt * (hy - LV[4, 1, i, w])
            LV[4, 0, i, w], LV[4, 1, i, w] = lx, ly
            ratio = math.sqrt(lx * lx + ly * ly) / fp[5]
            x = _count_in(ratio, ip[2], fp[2], fp[13], fp[14], fp[15], fp[16])
            LF[i, w] = x
            near = _in_band(x, fp[9])
            win = _window(windows, near)
            if smoothing > 1 and 1 <= near < windows.size:  # the average lags by about L steps
                win += 3 * smoothing
            nh, rn, _, _, done, _ = _rule_next(k, near, False, LI[6, i, w], LI[7, i, w], False,
                                               np.int64(-1), win, windows.size, ip[8], False,
                                               0, 0)
            LI[7, i, w], LI[6, i, w] = rn, nh
        capped = (not done) and (k - LI[8, i, w] >= est_cap)
        if not (done or capped):
            return False
        x = LF[i, w]
        if done:
            LI[2, i, w] = LI[6, i, w]
        else:
            guess = np.int64(0)
            if math.isfinite(x) and x >= 0.5:
                guess = np.int64(np.rint(x))
            LI[2, i, w] = guess if guess >= 1 else max(1, LI[2, i, w])
        LI[0, i, w] += 1
        LV[1, 0, i, w] = 0.0
        LV[1, 1, i, w] = 0.0
        if log:
            j = nfin[b]
            if j < fin_i.shape[1]:
                fin_i[b, j, 0], fin_i[b, j, 1], fin_i[b, j, 2] = k, i, LI[2, i, w]
                fin_i[b, j, 3], fin_i[b, j, 4] = LI[8, i, w], 1 if capped else 0
                fin_i[b, j, 5] = LI[10, i, w]
                fin_f[b, j] = x
            nfin[b] = j + 1
        return True

    @njit(inline="always", cache=True, error_model="numpy")
    def _send(s, n, LI, LV, LB, NV, NI, EH):
        """Every robot sends its velocity and versions (a counting vertex robot its virtual
        velocity upstream) into slot s of the network."""
        for i in range(n):
            for w in range(EH.shape[1]):
                vu = LI[0, i, w]
                e = LB[0, i, w] and (vu & 1) == 1
                EH[i, w] = e
                vx, vy = LV[0, 0, i, w], LV[0, 1, i, w]
                NV[0, s, 0, i, w], NV[0, s, 1, i, w] = vx, vy
                NV[1, s, 0, i, w] = LV[1, 0, i, w] if e else vx
                NV[1, s, 1, i, w] = LV[1, 1, i, w] if e else vy
                NI[0, s, i, w] = LI[1, i, w]
                NI[1, s, i, w] = vu

    @njit(inline="always", cache=True, error_model="numpy")
    def _sense(g, k, runs, nl, LI, LF, LV, LB, NV, NI, H, EH, RS, RU, RN, slow, bases,
               pred, succ, alive, crashed, vlist, fp, ip, windows, fin_i, fin_f, nfin,
               any_final):
        """Stage A of instant k for the lanes of group g: send, receive, adopt versions,
        then the vertex robots: news restarts a count, a counting one measures and
        finishes."""
        n = pred.size
        delay = ip[7]
        D = delay + 1
        alternate, loss, noise_v = ip[5], fp[12], fp[11]
        _send(k % D, n, LI, LV, LB, NV, NI, EH)
        s2 = (k - delay) % D
        keep_old = ip[0] == 2 or ip[1] == 2  # only sigma = 2 hears the previous instant
        hear = k >= delay
        if hear and loss > 0.0:
            for j in range(2):  # a variable, so that one compile serves both rows
                _uniform_rows(bases, n, j, RU, j)
        if hear and noise_v > 0.0:
            for j in range(4):
                _normal_rows(bases, n, 2 + j, RN, j, slow)
        for i in range(n):  # receive
            p_, q_ = pred[i], succ[i]
            live = alive[i]
            listening = alive[i] and not crashed[i]
            for w in range(RS.shape[1]):
                if keep_old:
                    LV[9, 0, i, w], LV[9, 1, i, w] = LV[7, 0, i, w], LV[7, 1, i, w]
                    LV[10, 0, i, w], LV[10, 1, i, w] = LV[8, 0, i, w], LV[8, 1, i, w]
                age_p, age_s = LI[11, i, w] + 1, LI[12, i, w] + 1
                fresh = False
                pvx, pvy = LV[5, 0, i, w], LV[5, 1, i, w]
                svx, svy = LV[6, 0, i, w], LV[6, 1, i, w]
                ver_p, ver_s = LI[13, i, w], LI[14, i, w]
                if hear:
                    okp = H[s2, p_, w] and live
                    oks = H[s2, q_, w] and live
                    if loss > 0.0:
                        okp = okp and RU[0, i, w] >= loss
                        oks = oks and RU[1, i, w] >= loss
                    npx, npy = NV[0, s2, 0, p_, w], NV[0, s2, 1, p_, w]
                    nsx, nsy = NV[1, s2, 0, q_, w], NV[1, s2, 1, q_, w]
                    if noise_v > 0.0:
                        npx += noise_v * RN[0, i, w]
                        npy += noise_v * RN[1, i, w]
                        nsx += noise_v * RN[2, i, w]
                        nsy += noise_v * RN[3, i, w]
                    nvp, nvs = NI[0, s2, p_, w], NI[1, s2, q_, w]
                    if okp:
                        pvx, pvy, age_p, ver_p, fresh = npx, npy, delay, nvp, True
                    if oks:
                        svx, svy, age_s, ver_s = nsx, nsy, delay, nvs
                LV[5, 0, i, w], LV[5, 1, i, w] = pvx, pvy
                LV[6, 0, i, w], LV[6, 1, i, w] = svx, svy
                LI[11, i, w], LI[12, i, w] = age_p, age_s
                LI[13, i, w], LI[14, i, w] = ver_p, ver_s
                LB[2, i, w] = fresh
                vu, vd = LI[0, i, w], LI[1, i, w]
                if alternate == 1 and (vu & 1) == 1:
                    if (age_p & 1) == 1:
                        pvx, pvy = -pvx, -pvy
                    if (age_s & 1) == 1:
                        svx, svy = -svx, -svy
                LV[7, 0, i, w], LV[7, 1, i, w] = pvx, pvy
                LV[8, 0, i, w], LV[8, 1, i, w] = svx, svy
                old_vu = vu  # adopt versions
                if listening:
                    vu, vd = max(vu, ver_p), max(vd, ver_s)
                vertex = LB[0, i, w]
                if not vertex:
                    vu = vd = max(vu, vd)
                LI[0, i, w], LI[1, i, w] = vu, vd
                RS[i, w] = vertex and vu > old_vu and (vu & 1) == 1
        _sense_vertices(g, k, runs, nl, LI, LF, LV, LB, RS, alive, crashed, vlist, fp, ip,
                        windows, fin_i, fin_f, nfin, any_final)

    @njit(inline="always", cache=True, error_model="numpy")
    def _sense_vertices(g, k, runs, nl, LI, LF, LV, LB, RS, alive, crashed, vlist, fp, ip,
                        windows, fin_i, fin_f, nfin, any_final):
        """Stage A's part of the vertex robots: news (``RS``) restarts a count, a counting
        one measures and may finish (``any_final``: a round ended in that lane)."""
        for w in range(any_final.size):
            any_final[w] = False
        for j in range(vlist.size):
            i = vlist[j]
            listening = alive[i] and not crashed[i]
            for w in range(any_final.size):
                if RS[i, w]:
                    _restart(LI, LF, LV, i, w, k, 1, fp[3], fp[4])
                if LB[0, i, w] and (LI[0, i, w] & 1) == 1 and listening:
                    if _count(runs[g, w], i, w, k, LI, LF, LV, LB, fp, ip, windows, fin_i,
                              fin_f, nfin, w < nl[g]):
                        any_final[w] = True

    @njit(inline="always", cache=True, error_model="numpy")
    def _clamp(nx, ny, ms):
        if ms > 0.0:
            speed = math.sqrt(nx * nx + ny * ny)
            scale = min(1.0, ms / max(speed, 2.2250738585072014e-308))
            nx, ny = nx * scale, ny * scale
        return nx, ny

    @njit(inline="always", cache=True, error_model="numpy")
    def _act(LQ, LI, LV, LB, vnew, EH, RQ, slow, bases, pred, succ, alive, crashed, vlist,
             fp, ip, nv, vx):
        """Stage B of an instant for the lanes of a group: the velocity commands (every
        robot of a counted chain by the midpoint law, every other by the formation law's
        ``nv``, then the vertex robots by its ``vx``), then the move."""
        n = pred.size
        noise_q, ms, alpha_e, alpha_f, dt = fp[10], fp[6], fp[0], fp[1], fp[7]
        beta = fp[17]
        old_e, old_f = ip[0] == 2, ip[1] == 2
        if noise_q > 0.0:
            for j in range(4):
                _normal_rows(bases, n, 6 + j, RQ, j, slow)
        for i in range(n):
            p_, q_ = pred[i], succ[i]
            still = crashed[i] or not alive[i]
            for w in range(vnew.shape[2]):
                cnt = (LI[0, i, w] & 1) == 1
                alpha = alpha_e if cnt else alpha_f
                old = old_e if cnt else old_f
                qpx, qpy, qsx, qsy = LQ[0, p_, w], LQ[1, p_, w], LQ[0, q_, w], LQ[1, q_, w]
                if noise_q > 0.0:
                    qpx += noise_q * RQ[0, i, w]
                    qpy += noise_q * RQ[1, i, w]
                    qsx += noise_q * RQ[2, i, w]
                    qsy += noise_q * RQ[3, i, w]
                jv = 9 if old else 7
                if cnt:  # the estimation's law (3)/(16)
                    nx = _mid(LQ[0, i, w], qpx, qsx, LV[jv, 0, i, w], LV[jv + 1, 0, i, w],
                              alpha)
                    ny = _mid(LQ[1, i, w], qpy, qsy, LV[jv, 1, i, w], LV[jv + 1, 1, i, w],
                              alpha)
                else:  # the formation law, whichever is registered
                    nx = nv(LQ[0, i, w], qpx, qsx, LV[0, 0, i, w], LV[jv, 0, i, w],
                            LV[jv + 1, 0, i, w], dt, alpha, beta)
                    ny = nv(LQ[1, i, w], qpy, qsy, LV[0, 1, i, w], LV[jv, 1, i, w],
                            LV[jv + 1, 1, i, w], dt, alpha, beta)
                if LB[0, i, w] or still:
                    nx, ny = 0.0, 0.0
                vnew[0, i, w], vnew[1, i, w] = _clamp(nx, ny, ms)
        for j in range(vlist.size):  # a vertex robot follows its predecessor, or holds
            i = vlist[j]
            p_ = pred[i]
            still = crashed[i] or not alive[i]
            for w in range(EH.shape[1]):
                vu, vd, count = LI[0, i, w], LI[1, i, w], LI[2, i, w]
                follow = (LB[0, i, w] and not LB[1, i, w] and (vu & 1) == 0
                          and (vd & 1) == 0 and count > 0)
                if follow and not still:
                    qpx, qpy = LQ[0, p_, w], LQ[1, p_, w]
                    if noise_q > 0.0:
                        qpx += noise_q * RQ[0, i, w]
                        qpy += noise_q * RQ[1, i, w]
                    jv = 9 if old_f else 7
                    c = max(count, 1)
                    nx = vx(LQ[0, i, w], qpx, LV[0, 0, i, w], LV[jv, 0, i, w],
                            LV[2, 0, i, w] / c, dt, alpha_f, beta)
                    ny = vx(LQ[1, i, w], qpy, LV[0, 1, i, w], LV[jv, 1, i, w],
                            LV[2, 1, i, w] / c, dt, alpha_f, beta)
                    vnew[0, i, w], vnew[1, i, w] = _clamp(nx, ny, ms)
        for i in range(n):  # the move
            moves = alive[i] and not crashed[i]
            for w in range(vnew.shape[2]):
                if moves:
                    LQ[0, i, w] = _move(LQ[0, i, w], LV[0, 0, i, w], dt)
                    LQ[1, i, w] = _move(LQ[1, i, w], LV[0, 1, i, w], dt)
                LV[0, 0, i, w], LV[0, 1, i, w] = vnew[0, i, w], vnew[1, i, w]
        for j in range(vlist.size):
            i = vlist[j]
            for w in range(EH.shape[1]):
                if EH[i, w]:
                    LV[1, 0, i, w] = -LV[1, 0, i, w]
                    LV[1, 1, i, w] = -LV[1, 1, i, w]

    @njit(inline="always", cache=True, error_model="numpy")
    def _error(LQ, w, verts, r_star):
        m = verts.size
        worst = 0.0
        for j in range(m):
            v, u = verts[j], verts[(j + 1) % m]
            dx = (LQ[0, v, w] - LQ[0, u, w]) - r_star[j, 0]
            dy = (LQ[1, v, w] - LQ[1, u, w]) - r_star[j, 1]
            e = math.sqrt(dx * dx + dy * dy)
            if not (e <= worst):  # NaN propagates as NumPy's max does
                worst = e
        return worst if math.isfinite(worst) else math.inf

    @njit(inline="always", cache=True, error_model="numpy")
    def _lanes(g, runs, nl, into, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok, LQ, LI, LF,
               LV, LB, NV, NI, H):
        """Copy the runs of group g into its lanes (``into``), or its real lanes back."""
        n, D = Q.shape[1], H.shape[0]
        for w in range(nl[g] if not into else _W):
            b = runs[g, w]
            if into:
                for i in range(n):
                    LQ[0, i, w], LQ[1, i, w] = Q[b, i, 0], Q[b, i, 1]
                    LF[i, w] = st_f[0, b, i]
                    for f in range(LI.shape[0]):
                        LI[f, i, w] = st_i[f, b, i]
                    for f in range(LV.shape[0]):
                        LV[f, 0, i, w], LV[f, 1, i, w] = st_v[f, b, i, 0], st_v[f, b, i, 1]
                    for f in range(LB.shape[0]):
                        LB[f, i, w] = st_b[f, b, i]
                    for s in range(D):
                        H[s, i, w] = h_ok[s, b, i]
                        for a in range(2):
                            NI[a, s, i, w] = net_i[a, s, b, i]
                            NV[a, s, 0, i, w] = net_v[a, s, b, i, 0]
                            NV[a, s, 1, i, w] = net_v[a, s, b, i, 1]
            else:
                for i in range(n):
                    Q[b, i, 0], Q[b, i, 1] = LQ[0, i, w], LQ[1, i, w]
                    st_f[0, b, i] = LF[i, w]
                    for f in range(LI.shape[0]):
                        st_i[f, b, i] = LI[f, i, w]
                    for f in range(LV.shape[0]):
                        st_v[f, b, i, 0], st_v[f, b, i, 1] = LV[f, 0, i, w], LV[f, 1, i, w]
                    for f in range(LB.shape[0]):
                        st_b[f, b, i] = LB[f, i, w]
                    for s in range(D):
                        h_ok[s, b, i] = H[s, i, w]
                        for a in range(2):
                            net_i[a, s, b, i] = NI[a, s, i, w]
                            net_v[a, s, b, i, 0] = NV[a, s, 0, i, w]
                            net_v[a, s, b, i, 1] = NV[a, s, 1, i, w]

    @njit(inline="always", cache=True, error_model="numpy")
    def _needs_world(g, k, runs, nl, LI, nfin, F, alive, crashed, ignore, silence, marks):
        """Whether a run of group g stops at instant k for the world: its log of rounds is
        full, or a robot has not heard a neighbour for ``silence`` instants (its mark set)."""
        n = alive.size
        stop = False
        for w in range(nl[g]):
            b = runs[g, w]
            if nfin[b] + n > F:
                marks[b, 2] = k
                stop = True
            elif silence > 0:
                for i in range(n):
                    if alive[i] and not crashed[i] and not ignore[i] and (
                            LI[11, i, w] >= silence or LI[12, i, w] >= silence):
                        marks[b, 1] = k
                        stop = True
                        break
        return stop

    @njit(inline="always", cache=True, error_model="numpy")
    def _formed(g, k, k0, runs, nl, LQ, LI, alive, verts, r_star, tol, ip, errs, formed,
                last_bad, last_err):
        """Each run's vertex error at instant k, its last instant off tolerance and whether it
        is formed there (bit 0: within tolerance, bit 1: no count on)."""
        E_known, may_stop, history = ip[10], ip[12], ip[13]
        for w in range(nl[g]):
            b = runs[g, w]
            err = _error(LQ, w, verts, r_star)
            if history == 1:
                errs[k - k0 - 1, b] = err
            last_err[b] = err
            if E_known == 1:
                if not (err < tol):
                    last_bad[b] = k
                if may_stop == 1 and err < tol:
                    odd = False
                    for i in range(alive.size):
                        if alive[i] and (LI[0, i, w] & 1) == 1:
                            odd = True
                    formed[k - k0 - 1, b] = 1 if odd else 3

    @njit(cache=True, error_model="numpy")
    def _group(g, runs, nl, k0, k1, stop_a, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok,
               pred, succ, alive, crashed, verts, vlist, r_star, fp, ip, windows, errs,
               formed, last_bad, last_err, fin_i, fin_f, nfin, ignore, marks, nv, vx):
        """The runs of group g (``_W`` lanes, robot i of every lane side by side) from instant
        k0 to k1 (and stage A of k1 with ``stop_a``), in lockstep. The group stops early
        where one of its runs needs the world (a silence, a full log), as the batch would
        there; it marks the instant each run's first round of counts ended, and at each
        instant whether each run is formed."""
        E_known = ip[10]
        D = ip[7] + 1
        n = pred.size
        F = fin_i.shape[1]
        LQ, LF, vnew = np.empty((2, n, _W)), np.empty((n, _W)), np.empty((2, n, _W))
        LI = np.empty((st_i.shape[0], n, _W), dtype=np.int64)
        LV = np.empty((st_v.shape[0], 2, n, _W))
        LB = np.empty((st_b.shape[0], n, _W), dtype=np.bool_)
        NV = np.empty((2, D, 2, n, _W))
        NI = np.empty((2, D, n, _W), dtype=np.int64)
        H = np.empty((D, n, _W), dtype=np.bool_)
        EH, RS = np.zeros((n, _W), dtype=np.bool_), np.zeros((n, _W), dtype=np.bool_)
        slow = np.zeros((n, _W), dtype=np.bool_)
        RU, RN, RQ = np.zeros((2, n, _W)), np.zeros((4, n, _W)), np.zeros((4, n, _W))
        bases = np.zeros(_W, dtype=np.uint64)
        any_final = np.zeros(_W, dtype=np.bool_)
        _lanes(g, runs, nl, True, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok, LQ, LI, LF,
               LV, LB, NV, NI, H)
        k = k0
        while True:
            s = k % D
            if k - k0 < D:  # the same in every slot once the chunk has filled them
                for i in range(n):
                    for w in range(bases.size):
                        H[s, i, w] = alive[i] and not crashed[i]
            for w in range(bases.size):
                bases[w] = _base(u64(ip[9]), u64(k), u64(runs[g, w]))
            _sense(g, k, runs, nl, LI, LF, LV, LB, NV, NI, H, EH, RS, RU, RN, slow, bases,
                   pred, succ, alive, crashed, vlist, fp, ip, windows, fin_i, fin_f, nfin,
                   any_final)
            if E_known == 0:
                for w in range(nl[g]):
                    b = runs[g, w]
                    if any_final[w] and marks[b, 0] < 0:
                        counting = False
                        for j in range(vlist.size):
                            i = vlist[j]
                            if LB[0, i, w] and (LI[0, i, w] & 1) == 1:
                                counting = True
                        if not counting:
                            marks[b, 0] = k
            if k == k1:  # stop_a: the first half of instant k1 only
                break
            _act(LQ, LI, LV, LB, vnew, EH, RQ, slow, bases, pred, succ, alive, crashed,
                 vlist, fp, ip, nv, vx)
            k += 1
            if k == k1 and stop_a == 0:
                break
            if _needs_world(g, k, runs, nl, LI, nfin, F, alive, crashed, ignore, ip[6],
                            marks):
                break
            _formed(g, k, k0, runs, nl, LQ, LI, alive, verts, r_star, fp[8], ip, errs,
                    formed, last_bad, last_err)
        _lanes(g, runs, nl, False, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok, LQ, LI, LF,
               LV, LB, NV, NI, H)

    @njit(parallel=True, cache=True, error_model="numpy")
    def _pass(runs, nl, k0, k1, stop_a, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok, pred,
              succ, alive, crashed, verts, vlist, r_star, fp, ip, windows, errs, formed,
              last_bad, last_err, fin_i, fin_f, nfin, ignore, marks, nv, vx):
        for g in prange(runs.shape[0]):  # the index as int64: prange's is unsigned, and
            # _group would be compiled for both (the parfor's typing sees the signed one)
            _group(np.int64(g), runs, nl, k0, k1, stop_a, Q, st_i, st_f, st_v, st_b, net_v,
                   net_i, h_ok, pred, succ, alive, crashed, verts, vlist, r_star, fp, ip,
                   windows, errs, formed, last_bad, last_err, fin_i, fin_f, nfin, ignore, marks,
                   nv, vx)


_I_STATE = ("vu", "vd", "count", None, None, None, "nhat", "run", "started", "samples",
            "trigger", "age_p", "age_s", "rp_ver", "rs_ver")
_V_STATE = ("V", "virt", "up_r_star", "heard", "lockin", "raw_p", "raw_s", "rp_v", "rs_v",
            "rp_old", "rs_old")
_B_STATE = ("is_vertex", "is_anchor", "fresh_p")


def _pack(st):
    """The state's arrays stacked by kind, as the kernel reads them."""
    B, cap = st.vu.shape
    st_i = np.zeros((len(_I_STATE), B, cap), dtype=np.int64)
    codes = {name: c for c, name in enumerate(TRIGGERS)}
    for j, name in enumerate(_I_STATE):
        if name == "trigger":
            trig = np.zeros((B, cap), dtype=np.int64)
            for value in set(st.trigger.ravel().tolist()):
                trig[st.trigger == value] = codes[value]
            st_i[j] = trig
        elif name is not None:
            st_i[j] = getattr(st, name)
    st_v = np.ascontiguousarray(np.stack([getattr(st, f) for f in _V_STATE]))
    st_b = np.ascontiguousarray(np.stack([getattr(st, f) for f in _B_STATE]))
    st_f = np.ascontiguousarray(st.last_x[None].astype(float))
    return st_i, st_f, st_v, st_b


def _unpack(st, st_i, st_f, st_v, st_b) -> None:
    """The kernel's output arrays as the state's fields (views: the pass that made them is
    the accepted one, and nothing else holds them)."""
    for j, name in enumerate(_I_STATE):
        if name == "trigger":
            st.trigger = np.asarray(TRIGGERS, dtype=object)[st_i[j]]
        elif name is not None:
            setattr(st, name, st_i[j])
    for j, name in enumerate(_V_STATE):
        setattr(st, name, st_v[j])
    for j, name in enumerate(_B_STATE):
        setattr(st, name, st_b[j])
    st.last_x = st_f[0]


def _stop(world, k0: int, k1: int, marks, formed, start_bad) -> tuple[int, int, bool]:
    """Where the batch must stop, from what each run met on its own: ``(instant, code,
    stop_a)``. A silence or a full log stops every run at the top of that instant; the end of
    the first round (the last run's) ends a mission without formation after the first half
    of that instant, or sets the formation's start after it; a formed batch stops there."""
    top = [int(x) for x in marks[:, 1:].ravel() if x >= 0]
    t_top = min(top) if top else None
    code_top = None
    if t_top is not None:
        code_top = SILENT if (marks[:, 1] == t_top).any() else FULL
    done = np.where(world.fused_done >= 0, world.fused_done, marks[:, 0])
    if world.E is None and (done >= 0).all():
        E = int(done.max())
        if t_top is None or t_top > E:
            if world.formation is None:
                return E, COUNTS_DONE, True
            if t_top is None or t_top > E + 1:
                return E + 1, E_SET, False
    if t_top is not None:
        return t_top, code_top, False
    if formed.size:
        hit = world.first_settled(k0 + 1, formed, start_bad)
        if hit is not None:
            return hit, FORMED, False
    return k1, END, False


def run_chunk(world, k0: int, k1: int, *, may_stop: bool, ignore) -> tuple[int, int, list]:
    """Run instants ``k0 .. k1 - 1`` of ``world`` (a ``sim.mission`` world on this backend) in
    the kernel. Returns the instant reached, why the call ended (``END``, ``E_SET``,
    ``COUNTS_DONE``, ``SILENT``, ``FORMED``, ``FULL``) and the rounds that ended, as
    ``(instant, run, robot, count, value, started, forced, trigger)``, in the order the NumPy
    backend logs them.

    The runs are stepped in groups of ``_W`` side by side (robot i of each run adjacent in
    memory; the last group padded with copies of the last run, whose results are dropped),
    each group through the whole chunk, and a group stops early where one of its runs meets
    a silence or a full log; where the batch must stop earlier than some run went (a silence
    or the end of the first round in another run, a formed batch), the chunk is run again
    from its start up to that instant. The random numbers are functions of (instant, run,
    robot), so the second pass repeats the first exactly, and a run does not depend on the
    group it is stepped in."""
    st, p, net, topo = world.robots.st, world.p, world.net, world.topo
    B, cap = st.vu.shape
    if getattr(world, "fused_done", None) is None:
        world.fused_done = np.full(B, -1, dtype=np.int64)
    fp, ip = _params(world, may_stop)
    D = p.delay + 1
    h_ok = getattr(net, "h_ok_runs", None)  # per run, once this backend has run
    if h_ok is None:
        h_ok = np.broadcast_to(net.h_ok[:, None, :], (D, B, cap))
    topo_arrays = (np.ascontiguousarray(topo.pred), np.ascontiguousarray(topo.succ),
                   np.ascontiguousarray(topo.alive), np.ascontiguousarray(world.crashed),
                   np.asarray(topo.vertices, dtype=np.int64),
                   np.ascontiguousarray(topo.r_star, dtype=float))
    windows = world.windows(cap)
    ignore = np.ascontiguousarray(ignore, dtype=np.bool_)
    pp_law = world.pp.law

    groups = -(-B // _W)
    runs = np.minimum(np.arange(groups * _W).reshape(groups, _W), B - 1)
    nl = np.minimum(B - _W * np.arange(groups), _W).astype(np.int64)
    vlist = np.flatnonzero(st.is_vertex.any(axis=0)).astype(np.int64)

    def one_pass(stop_at: int, stop_a: bool):
        # the kernel's own copies of the world, which stays as it was until _take
        Q = np.array(world.Q, dtype=float, order="C")
        st_i, st_f, st_v, st_b = _pack(st)
        net_v = np.ascontiguousarray(np.stack([net.hs_v, net.hp_v]))
        net_i = np.ascontiguousarray(np.stack([net.hs_ver, net.hp_ver]))
        h = np.array(h_ok, order="C")
        last_bad, last_err = world.last_bad.copy(), world.last_err.astype(float)
        K = max(stop_at - k0, 1)
        errs = np.zeros((K if world.history else 1, B))
        formed = np.zeros((K if may_stop else 0, B), dtype=np.int8)
        F = 4 * cap + 16
        fin_i, fin_f = np.empty((B, F, 6), dtype=np.int64), np.empty((B, F))  # nfin read
        nfin = np.zeros(B, dtype=np.int64)
        marks = np.full((B, 3), -1, dtype=np.int64)
        _pass(runs, nl, k0, stop_at, int(stop_a), Q, st_i, st_f, st_v, st_b, net_v, net_i,
              h, *topo_arrays[:5], vlist, topo_arrays[5], fp, ip, windows, errs,
              formed if may_stop else np.zeros((1, B), dtype=np.int8), last_bad, last_err,
              fin_i, fin_f, nfin, ignore, marks, *law_functions(pp_law))
        return (Q, (st_i, st_f, st_v, st_b), net_v, net_i, h, last_bad, last_err, errs,
                formed, fin_i, fin_f, nfin, marks)

    out = one_pass(k1, False)
    marks, formed = out[-1], out[8]
    k, code, stop_a = _stop(world, k0, k1, marks, formed, world.last_bad)
    stopped = np.where(marks[:, 1] >= 0, marks[:, 1], np.where(marks[:, 2] >= 0, marks[:, 2],
                                                                k1))
    if stop_a or (code != END and not (stopped == k).all()):
        out = one_pass(k, stop_a)
    return _take(world, out, k0, k, code, stop_a)


def _params(world, may_stop: bool) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's float and integer parameters."""
    pp, p = world.pp, world.p
    r1, r2, fb1, logc = _latest_constants(pp.delta_e)
    fp = np.array([pp.alpha_e, pp.alpha_f, pp.delta_e, pp.excitation[0], pp.excitation[1],
                   pp.exc_norm, -1.0 if pp.max_speed is None else pp.max_speed, world.dt,
                   world.tol, pp.rule.band, p.noise_position, p.noise_velocity, p.loss, r1, r2,
                   fb1, logc, pp.beta_f])
    sigma_f = pp.sigma_f if pp.law.uses_sigma else 1
    ip = np.array([pp.sigma_e, sigma_f, STRATEGY_CODES[pp.strategy], pp.smoothing,
                   pp.est_cap, int(pp.alternate), pp.silence, p.delay, pp.rule.min_window,
                   p.seed, int(world.E is not None), int(world.formation is not None),
                   int(may_stop), int(world.history)], dtype=np.int64)
    return fp, ip


def _take(world, out, k0: int, k: int, code: int, stop_a: bool):
    """Make the accepted pass the world's state; returns what ``run_chunk`` returns."""
    st, net = world.robots.st, world.net
    B = st.vu.shape[0]
    Q, packed, net_v, net_i, h, last_bad, last_err, errs, formed, fin_i, fin_f, nfin, marks = out
    fresh = (world.fused_done < 0) & (marks[:, 0] >= 0)
    world.fused_done[fresh] = marks[fresh, 0]
    world.Q = Q
    _unpack(st, *packed)
    net.hs_v, net.hp_v = net_v[0], net_v[1]
    net.hs_ver, net.hp_ver = net_i[0], net_i[1]
    net.h_ok_runs = h
    world.last_bad[:] = last_bad
    measured = k - k0 if stop_a else k - k0 - 1
    if world.history and measured > 0:
        world.errors.extend(errs[:measured])
    if measured > 0:
        world.last_err = last_err
    finals = []
    for b in range(B):
        for j in range(int(nfin[b])):
            kk, i, cnt, started, forced, trig = (int(x) for x in fin_i[b, j])
            val = float(fin_f[b, j])
            finals.append((kk, b, i, cnt, val if math.isfinite(val) else None, started,
                           bool(forced), TRIGGERS[trig]))
    finals.sort(key=lambda f: (f[0], f[1], f[2]))
    return int(k), int(code), finals


if fused.available():  # pragma: no branch

    @njit(inline="always", cache=True, error_model="numpy")
    def _wrong(x, has_truth, t):
        """Whether estimate ``x`` rounds to another count than the truth ``t`` (never, where
        no truth is given)."""
        return has_truth and not (math.isfinite(x) and np.rint(x) == t)

    @njit(parallel=True, cache=True, error_model="numpy")
    def _rule_steps(k0, ratios, strategy, delta, r1, r2, fb1, logc, band, min_window,
                    windows, nhat, run, done, stopped, estimate, truth, last_wrong,
                    settle_until_stop, ended, max_steps, values, need):
        """The stopping rule over a chunk of instants, every estimating robot on its own
        (they are independent; the engine never steps past the phase's earliest possible
        end, so the phase can end only at the chunk's last row). Returns the row at which the
        phase ended (-1: none), or -2 when some robot needed a window beyond the table (its
        ``need`` says which; nothing is kept then and the caller calls again)."""
        K, M = ratios.shape
        keep_all = values.shape[0] == K  # else only the last row is kept
        keep_wrong, has_truth, nw = last_wrong.size > 0, truth.size > 0, windows.size
        for e in prange(M):
            xs = np.empty(K)
            for j in range(K):  # independent of each other: they overlap in the pipeline
                xs[j] = _count_in(ratios[j, e], strategy, delta, r1, r2, fb1, logc)
            if keep_all:
                for j in range(K):
                    values[j, e] = xs[j]
            else:
                values[0, e] = xs[K - 1]
            t = truth[e] if has_truth else -1
            nh, rn, dn = nhat[e], run[e], done[e]
            lw = last_wrong[e] if keep_wrong else -1
            for j in range(K):
                near = _in_band(xs[j], band)
                nh, rn, dn, lw, stop, nd = _rule_next(
                    k0 + j, near, _wrong(xs[j], has_truth, t), nh, rn, dn, lw,
                    _window(windows, near), nw, min_window, keep_wrong, settle_until_stop,
                    ended)
                if stop:
                    stopped[e], estimate[e] = k0 + j, near
                if nd >= 0:
                    need[e] = nd
                    break
            nhat[e], run[e], done[e] = nh, rn, dn
            if keep_wrong:
                last_wrong[e] = lw
        if need.max() >= 0:
            return -2
        if ended == 0 and (done.all() or k0 + K - 1 >= max_steps):
            return K - 1
        return -1

    @njit(inline="always", cache=True, error_model="numpy")
    def _chains(S, nt, kf, b0, W, m, P, M, k0, consts, tables, intervals, books):
        """The rule for the chains of a group over the ``nt`` instants from ``kf`` (of the
        call) whose squared probe speeds ``S`` holds, chain by chain: each chain is on its
        own, so its instants run back to back (its branches then follow the chain, which
        the processor predicts far better than a step's chains one after another)."""
        strategy, delta, r1, r2, fb1, logc, band, min_window, settle_until_stop, ended = consts
        windows, regions, r_low, den, truth = tables
        lo, hi, near_r, wrong_r = intervals
        nhat, run, done, stopped, estimate, last_wrong, need = books
        keep_wrong, has_truth, nw = last_wrong.size > 0, truth.size > 0, windows.size
        for j in range(m):
            for r in range(W):
                e = (b0 + r) * m + j
                col = j * W + r
                nh, rn, dn = nhat[e], run[e], done[e]
                t = truth[e] if has_truth else -1
                lw = last_wrong[e] if keep_wrong else -1
                ph = kf % P
                for tt in range(nt):
                    h = ph * M + col
                    ph = ph + 1 if ph + 1 < P else 0
                    s2 = S[col, tt]
                    if lo[h] <= s2 < hi[h]:
                        near, wrong = near_r[h], wrong_r[h]
                    else:
                        x = _count_in(np.sqrt(s2) / den[e], strategy, delta, r1, r2, fb1, logc)
                        near, wrong = _in_band(x, band), _wrong(x, has_truth, t)
                        lo[h], hi[h], near_r[h], wrong_r[h] = _region(x, t, band, regions,
                                                                      r_low, den[e])
                    nh, rn, dn, lw, stop, nd = _rule_next(
                        k0 + kf + tt, near, wrong, nh, rn, dn, lw, _window(windows, near),
                        nw, min_window, keep_wrong, settle_until_stop, ended)
                    if stop:
                        stopped[e], estimate[e] = k0 + kf + tt, near
                    if nd >= 0:
                        need[e] = nd
                nhat[e], run[e], done[e] = nh, rn, dn
                if keep_wrong:
                    last_wrong[e] = lw

    @njit(parallel=True, cache=True, error_model="numpy")
    def _whole_rule(q, v, vo, sigma, alpha, dt, steps, loc, ent, kind, idx, exc, probe, G,
                    den, k0, strategy, delta, r1, r2, fb1, logc, band, min_window, windows,
                    regions, r_low, nhat, run, done, stopped, estimate, truth, last_wrong,
                    settle_until_stop, ended, last_ratio, last_x, need):
        """The estimation phase of small rings with the stopping rule in the kernel:
        ``fused._whole``'s stepping (``G`` rings back to back per thread), and after each
        step, for each chain of each ring, the ratio its estimator measures (speed of the
        predecessor at ``probe[j]`` over the virtual robot's, ``den``), its estimate
        (``_count_in``) and the rule (``_rule_next``), as ``_rule_steps`` does from the
        ratios. The squared speeds of ``_T`` steps are kept and the rule then runs over them
        chain by chain (``_chains``). Nothing per step leaves the kernel: the last step's
        ratios and estimates go to ``last_ratio``, ``last_x`` (runs times chains, flat).

        The estimate is a monotone function of the ratio, so each robot keeps the interval of
        ratios over which the rule's view of its estimate (the integer it is in band of, if
        any, and whether it rounds to a wrong count) cannot change (``_region``, from
        ``regions``), one for each instant modulo 2 (sigma = 1) or 4 (sigma = 2); while the
        ratio stays inside, the estimate itself is not needed."""
        B, n = q.shape[0], q.shape[2]
        m = probe.shape[0]
        par = np.zeros((2, 1))
        for g in prange((B + G - 1) // G):
            b0 = g * G
            W = min(G, B - b0)
            buf = np.empty((2, 5, W * n))
            fused._load(buf, q, v, vo, b0, W, n)
            # one interval per robot and instant modulo P: while a chain settles its ratio
            # alternates with the excitation (sigma = 1), or cycles over 4 instants (sigma = 2)
            M = W * m
            P = 2 if sigma == 1 else 4
            lo, hi = np.full(P * M, np.inf), np.full(P * M, -np.inf)
            near_r, wrong_r = np.full(P * M, -1, np.int64), np.zeros(P * M, np.bool_)
            S = np.empty((M, _T))
            iq, iv, iw, iqn, ivn = 0, 1, 2, 3, 4
            for k in range(steps):
                fused._sweep(buf, iq, iv, iw, iqn, ivn, W, n, sigma, alpha, dt, loc, ent,
                             kind, idx, par, exc, k, b0)
                iq, iv, iw, iqn, ivn = iqn, ivn, iv, iq, iw
                vx, vy = buf[0, iv], buf[1, iv]
                t = k % _T
                for j in range(m):
                    for r in range(W):  # the row of robot probe[j]: adjacent numbers
                        a_ = probe[j] * W + r
                        S[j * W + r, t] = vx[a_] ** 2 + vy[a_] ** 2
                if t == _T - 1 or k == steps - 1:
                    _chains(S, t + 1, k - t, b0, W, m, P, M, k0,
                            (strategy, delta, r1, r2, fb1, logc, band, min_window,
                             settle_until_stop, ended),
                            (windows, regions, r_low, den, truth), (lo, hi, near_r, wrong_r),
                            (nhat, run, done, stopped, estimate, last_wrong, need))
            vx, vy = buf[0, iv], buf[1, iv]
            for r in range(W):  # the last step's ratios and estimates
                for j in range(m):
                    a_ = probe[j] * W + r
                    e = (b0 + r) * m + j
                    last_ratio[e] = np.sqrt(vx[a_] ** 2 + vy[a_] ** 2) / den[e]
                    last_x[e] = _count_in(last_ratio[e], strategy, delta, r1, r2, fb1, logc)
            fused._store(buf, q, v, vo, b0, W, n, iq, iv, iw)

    @njit(inline="always", cache=True, error_model="numpy")
    def _region(x, t, band, regions, r_low, den):
        """The interval ``[lo, hi)`` of squared speeds of the predecessor around an estimate
        ``x`` over which what the rule sees stays as it is (empty where unknown), with what
        it sees there: ``(lo, hi, near, wrong)``, the integer the estimate is in band of (or
        -1), and, against the truth ``t`` (``-1``: none), whether it rounds to another count.
        From the ratios of ``regions`` (``region_table``): a count's band, or the gap between
        two bands (split at the half-integer only where it rounds to the truth on one side);
        from ``r_low`` on where the estimate is undefined or below 0.5. The bounds are the
        ratio's times ``den`` (the virtual robot's speed), squared, and moved inwards by 8
        units in the last place: then every squared speed inside gives a ratio (``sqrt(s2) /
        den``, rounded) inside the ratios' interval."""
        a, z, near, wrong = np.inf, -np.inf, np.int64(-1), t >= 0
        if not (math.isfinite(x) and x >= 0.5):
            a, z = r_low, np.inf
        else:
            c = np.int64(np.rint(x))
            g = c if x > c else c - 1  # the gap above count g
            if abs(x - c) <= band:
                if 1 <= c < regions.shape[0]:
                    a, z, near, wrong = regions[c, 0], regions[c, 1], c, t >= 0 and c != t
            elif 1 <= g < regions.shape[0]:
                if t == g or t == g + 1:
                    if x < g + 0.5:
                        a, z, wrong = regions[g, 2], regions[g, 3], t != g
                    else:
                        a, z, wrong = regions[g, 4], regions[g, 5], t != g + 1
                else:
                    a, z = regions[g, 2], regions[g, 5]
        eps = 8.0 * 2.220446049250313e-16
        return (a * den) ** 2 * (1.0 + eps), (z * den) ** 2 * (1.0 - eps), near, wrong

    @njit(cache=True, error_model="numpy")
    def _first_at_least(t, a, z, strategy, delta, r1, r2, fb1, logc):
        """The smallest ratio in ``[a, z)`` whose estimate is at least ``t`` (bisection over
        the estimate as the kernel computes it, which grows with the ratio there); ``z`` if
        none."""
        if _count_in(a, strategy, delta, r1, r2, fb1, logc) >= t:
            return a
        for _ in range(2100):
            mid = 0.5 * (a + z)
            if mid <= a or mid >= z:
                break
            if _count_in(mid, strategy, delta, r1, r2, fb1, logc) >= t:
                z = mid
            else:
                a = mid
        return z

    @njit(cache=True, error_model="numpy")
    def _branch_end(strategy, delta, r1, r2, fb1, logc):
        """The ratio where the estimate, growing from 1 at ratio 0, stops being defined (it
        tends to infinity there)."""
        a, z = 0.0, 1e300
        for _ in range(2100):
            mid = 0.5 * (a + z)
            if mid <= a or mid >= z:
                break
            x = _count_in(mid, strategy, delta, r1, r2, fb1, logc)
            if math.isfinite(x) and x >= 0.5:
                a = mid
            else:
                z = mid
        return z

    @njit(cache=True, error_model="numpy")
    def _region_bounds(top, band, eta, r_low, strategy, delta, r1, r2, fb1, logc):
        out = np.full((top, 6), np.inf)
        for c in range(1, top):
            ts = (c - band + eta, c + band - eta, c + band + eta, c + 0.5 - eta,
                  c + 0.5 + eta, c + 1 - band - eta)
            for i in range(6):
                out[c, i] = _first_at_least(ts[i], 0.0, r_low, strategy, delta, r1, r2, fb1,
                                            logc)
        return out


def region_of(x: float, den: float, strategy: str, delta: float, band: float,
              truth: int = -1, top: int = 64) -> tuple[float, float, int, bool]:
    """The in-kernel rule's interval ``[lo, hi)`` of squared predecessor speeds around an
    estimate ``x`` (virtual robot's speed ``den``), with the integer the estimate is in band
    of there (``-1``: none) and whether it rounds to another count than ``truth`` (``-1``:
    none given, then ``False``). Every squared speed inside gives an estimate that the rule
    sees alike; ``lo = inf`` where there is no such interval.

    Examples
    --------
    >>> lo, hi, near, wrong = region_of(20.1, 1.0, "two-instant", 0.005, 0.25, truth=20)
    >>> near, wrong, lo < hi
    (20, False, True)
    """
    regions, r_low = region_table(strategy, delta, band, top)
    lo, hi, near, wrong = _region(float(x), int(truth), float(band), regions, float(r_low),
                                  float(den))
    return float(lo), float(hi), int(near), bool(wrong)


#: How far inside its band edges (in counts) a region of ``region_table`` stays: far more
#: than the rounding of the estimate's formula (about 1e-13 for counts in the hundreds).
REGION_MARGIN = 1e-7


def region_table(strategy: str, delta: float, band: float, top: int):
    """For the in-kernel rule: ``(regions, r_low)``. ``regions[c]`` holds, for each count
    ``c`` from 1 to ``top - 1``, the ratios where the estimate reaches ``c - band``,
    ``c + band``, ``c + band``, ``c + 0.5``, ``c + 0.5`` and ``c + 1 - band``, each moved
    ``REGION_MARGIN`` inwards (up from a lower end, down from an upper end); so the ratios
    in ``[regions[c, 0], regions[c, 1])`` are in ``c``'s band, those in ``[regions[c, 2],
    regions[c, 5])`` in the gap above it, the first half of which (``[regions[c, 2],
    regions[c, 3])``) rounds to ``c`` and the second (``[regions[c, 4], regions[c, 5])``)
    to ``c + 1``. From ``r_low`` on, every estimate is undefined or below 0.5.

    Examples
    --------
    >>> regions, r_low = region_table("two-instant", 0.005, 0.25, 64)
    >>> lo, hi = regions[20, 0], regions[20, 1]
    >>> [round(count_of(r, 0.005, "two-instant"), 3) for r in (lo, hi)]
    [19.75, 20.25]
    >>> count_of(r_low, 0.005, "two-instant")
    nan
    """
    code = STRATEGY_CODES[strategy]
    key = (code, float(delta), float(band), int(top))
    cache = region_table.__dict__.setdefault("cache", {})
    if key not in cache:
        consts = _latest_constants(delta)
        r_end = _branch_end(code, float(delta), *consts)
        # beyond the branch the estimate is undefined, then (latest) grows again towards its
        # limit at infinite ratio, which must stay below 0.5 for the region to hold
        beyond = count_of(1e300, delta, strategy)
        low = (_count_scalar(0.0, code, float(delta), *consts) >= 0.5
               and not (beyond >= 0.5 - REGION_MARGIN))
        cache[key] = (_region_bounds(int(top), float(band), REGION_MARGIN, r_end, code,
                                     float(delta), *consts), r_end if low else np.inf)
    return cache[key]


#: The largest window table the in-kernel rule takes (``ruled_estimation_steps``): a count
#: ``c`` can reach its window only after ``4 c`` instants in band, so the table covers every
#: run up to ``4 * RULED_TABLE_MAX`` instants.
RULED_TABLE_MAX = 2048


def ruled_table_size(k_end: int) -> int:
    """The window table that the in-kernel rule needs up to instant ``k_end``: every count
    that could have been in band for ``4 c`` instants by then, and at least 64.

    Examples
    --------
    >>> ruled_table_size(100), ruled_table_size(2500)
    (64, 627)
    """
    return max(64, k_end // 4 + 2)


def ruled_estimation_steps(state: dict, consts: dict, k0: int, steps: int, books,
                           group=None) -> bool:
    """``fused.estimation_steps`` and ``stop_rule_steps`` in one compiled call, for small
    rings (``fused.records_needed`` false) whose history is not kept, up to instant
    ``4 * RULED_TABLE_MAX``: the state advances ``steps`` steps from instant ``k0`` and the
    stopping rule with it, and ``books`` (the engine's ``_Bookkeeping``) ends as
    ``stop_rule_steps`` leaves it on the ratios of instants ``k0 + 1 .. k0 + steps``, with
    the last one's ratios and estimates kept. Returns whether the phase ended at that one
    (the engine never steps past the phase's earliest possible end).

    Examples
    --------
    The ring of ``fused.estimation_steps``'s example, two steps: the first chain's estimator
    measures half the excitation and sits near 2 for both steps; the second's predecessor is
    a vertex robot, still, and its estimate is 1.

    >>> from types import SimpleNamespace
    >>> from polyformation.model.estimators import StopRule
    >>> z = np.zeros((1, 2, 4))
    >>> st = {"q": z.copy(), "v": z.copy(), "vo": z.copy(),
    ...       "virt": np.array([[[1.0, 1.0], [0.0, 0.0]]]), "old_virt": np.zeros((1, 2, 2))}
    >>> c = {"vidx": np.array([3, 0]), "pred_idx": np.array([2, 3]),
    ...      "pred_pred": np.array([1, 2]), "alpha": 0.5, "dt": 0.01, "sigma": 1}
    >>> m = (1, 2)
    >>> books = SimpleNamespace(rule=StopRule(), delta=0.005, sigma=1, strategy="latest",
    ...     history=False, nhat=np.full(m, -1), run=np.zeros(m, int), done=np.zeros(m, bool),
    ...     stopped=np.full(m, -1), estimate=np.zeros(m, int), truth=None, last_wrong=None,
    ...     settle_until_stop=False, phase_end=None, max_steps=1000, ratios=[], values=[],
    ...     end_at=lambda k, x: None)
    >>> ruled_estimation_steps(st, c, 0, 2, books)
    False
    >>> books.ratios[0].tolist(), books.nhat.tolist(), books.run.tolist()
    ([[0.5, 0.0]], [[2, 1]], [[2, 2]])
    """
    B, n = state["q"].shape[0], state["q"].shape[2]
    special, kind, idx, exc = fused.estimation_specials(state, consts)
    pred = fused._i64(consts["pred_idx"])
    m = pred.size
    shape = books.nhat.shape
    virt = state["virt"]
    den = np.ascontiguousarray(np.sqrt(virt[:, 0, :] ** 2 + virt[:, 1, :] ** 2).reshape(-1))
    r1, r2, fb1, logc = _latest_constants(books.delta)
    flat = [np.ascontiguousarray(a.reshape(-1)) for a in
            (books.nhat, books.run, books.done, books.stopped, books.estimate)]
    truth, lw = _truth_arrays(books, shape)
    top = ruled_table_size(k0 + steps)
    windows = _window_table(books, top)
    regions, r_low = region_table(books.strategy, books.delta, books.rule.band,
                                  1 << (top - 1).bit_length())
    if truth.size and truth.min() < 1:  # the region below 0.5 counts as wrong for truths >= 1
        r_low = np.inf
    last_ratio, last_x = np.empty(B * m), np.empty(B * m)
    need = np.full(B * m, -1, dtype=np.int64)
    _whole_rule(state["q"], state["v"], state["vo"], int(consts["sigma"]),
                float(consts["alpha"]), float(consts["dt"]), steps, special,
                np.arange(special.size, dtype=np.int64), kind, idx, exc, pred,
                fused.batch_group(n, B) if group is None else group, den, k0 + 1,
                STRATEGY_CODES[books.strategy], float(books.delta), r1, r2, fb1, logc,
                float(books.rule.band), int(books.rule.min_window), windows, regions,
                float(r_low), *flat, truth, lw,
                int(books.settle_until_stop), int(books.phase_end is not None), last_ratio,
                last_x, need)
    assert need.max() < 0, "the window table is sized so that no count can outgrow it"
    fused.alternate(state, steps)
    for name, a in zip(("nhat", "run", "done", "stopped", "estimate"), flat):
        getattr(books, name)[...] = a.reshape(shape)
    if books.last_wrong is not None:
        books.last_wrong[...] = lw.reshape(shape)
    ratio, x = last_ratio.reshape(shape), last_x.reshape(shape)
    books.ratios[:], books.values[:] = [ratio], [x]
    k = k0 + steps
    if books.phase_end is None and (books.done.all() or k >= books.max_steps):
        books.end_at(k, x)
        return True
    return False


def _truth_arrays(books, shape):
    """The truth per estimating robot (empty if none) and a copy of the last wrong instants,
    flat, for the compiled rule (copies, never read-only views: numba compiles anew for a
    read-only array)."""
    truth = (np.zeros(0, dtype=np.int64) if books.truth is None else
             np.array(np.broadcast_to(books.truth, shape).reshape(-1), dtype=np.int64))
    lw = (np.zeros(0, dtype=np.int64) if books.last_wrong is None
          else books.last_wrong.reshape(-1).copy())
    return truth, lw


def stop_rule_steps(books, k0: int, ratios) -> tuple[np.ndarray, bool]:
    """``estimators.stop_update`` and ``estimate_count`` for a whole chunk of instants of the
    estimation phase, compiled: the same integers, runs and stops as the NumPy bookkeeping
    (the tests compare them). ``books`` is the engine's ``_Bookkeeping``; returns the
    real-valued estimates of each instant (of the last one only when ``books.history`` is
    false) and whether the phase ended at the last one.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> from polyformation.model.estimators import StopRule
    >>> m = (1,)
    >>> books = SimpleNamespace(rule=StopRule(), delta=0.1, sigma=1, strategy="latest",
    ...     history=True,
    ...     nhat=np.full(m, -1), run=np.zeros(m, int), done=np.zeros(m, bool),
    ...     stopped=np.full(m, -1), estimate=np.zeros(m, int), truth=None, last_wrong=None,
    ...     settle_until_stop=False, phase_end=None, max_steps=1000,
    ...     end_at=lambda k, x: None)
    >>> values, end = stop_rule_steps(books, 1, np.zeros((50, 1)))
    >>> end, int(books.estimate[0]), int(books.stopped[0])
    (True, 1, 50)
    """
    K = ratios.shape[0]
    shape = ratios.shape[1:]
    flat = np.ascontiguousarray(ratios.reshape(K, -1), dtype=float)
    r1, r2, fb1, logc = _latest_constants(books.delta)
    state = [np.ascontiguousarray(a.reshape(-1)).copy() for a in
             (books.nhat, books.run, books.done, books.stopped, books.estimate)]
    truth, lw0 = _truth_arrays(books, shape)
    top = getattr(books, "_window_top", 64)
    while True:
        windows = _window_table(books, top)
        nhat, run, done, stopped, estimate = (a.copy() for a in state)
        lw = lw0.copy()
        values = np.empty((K if books.history else 1, flat.shape[1]))
        need = np.full(flat.shape[1], -1, dtype=np.int64)
        j = _rule_steps(k0, flat, STRATEGY_CODES[books.strategy], float(books.delta), r1, r2,
                        fb1, logc, float(books.rule.band), int(books.rule.min_window),
                        windows, nhat, run, done, stopped, estimate, truth, lw,
                        int(books.settle_until_stop), int(books.phase_end is not None),
                        int(books.max_steps), values, need)
        if j > -2:
            break
        top = max(2 * top, int(need.max()) + 1)
    books._window_top = top
    for name, a in zip(("nhat", "run", "done", "stopped", "estimate"),
                       (nhat, run, done, stopped, estimate)):
        getattr(books, name)[...] = a.reshape(shape)
    if books.last_wrong is not None:
        books.last_wrong[...] = lw.reshape(shape)
    values = values.reshape((values.shape[0],) + shape)  # every row, or the last one only
    if j >= 0:
        assert j == K - 1
        books.end_at(k0 + j, values[-1])
        return values, True
    return values, False


def _window_table(books, top: int) -> np.ndarray:
    """``StopRule.window`` for the integers ``0 .. top - 1`` (0: never)."""
    key = (books.rule, books.delta, books.sigma, top)
    cache = _window_table.__dict__.setdefault("cache", {})
    if key not in cache:
        cache[key] = np.array([books.rule.window(c, books.delta, books.sigma) if c >= 1
                               else np.iinfo(np.int64).max for c in range(top)],
                              dtype=np.int64)
    return cache[key]
