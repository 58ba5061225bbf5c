"""The mission engine's compiled backend (numba, optional extra ``compiled``): the robot program of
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

The formation law is whichever is registered (``model.formation_laws``): the kernel calls the
law's own two functions, compiled as first-class functions (``robot.compiled.law_functions``),
so one cached kernel runs every law. The count's formulas and the stopping rule's steps are
``sim.fused_rule``'s, shared with the phase engine's estimation.

Randomness is not NumPy's (``sim.counter_rng``): each random number is a hash of (seed,
instant, run, robot, stream) (``uniform``), so a run does not depend on how the runs are
spread over threads. A perturbed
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
from ..robot.compiled import law_functions
from . import fused
from .counter_rng import _base, _normal_rows, _uniform_rows, normal, uniform
from .kernel_records import Logs, Memory, Rings, Settings, Wires
from .fused_rule import (STRATEGY_CODES, _count_in, _in_band, _latest_constants, _rule_next,
                         _window, count_of)

__all__ = ["available", "uniform", "normal", "count_of", "TRIGGERS",
           "STRATEGY_CODES"]

#: The reasons a count starts, as the kernel stores them.
TRIGGERS = ("start", "news", "leave", "join", "r_star", "vertices")

# what ended a call
END, E_SET, COUNTS_DONE, SILENT, FORMED, FULL = range(6)

available = fused.available

numba = fused.numba

#: Runs stepped side by side by the mission kernel (robot i of each, adjacent in memory).
_W = 8


if fused.available():  # pragma: no branch
    njit, prange, u64 = numba.njit, numba.prange, numba.uint64
    _mid = njit(inline="always", cache=True, error_model="numpy")(laws.midpoint_law)
    _move = njit(inline="always", cache=True, error_model="numpy")(laws.move)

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
    def _group(g, runs, nl, k0, k1, stop_a, mem, wires, rings, settings, logs, nv, vx):
        """The runs of group g (``_W`` lanes, robot i of every lane side by side) from instant
        k0 to k1 (and stage A of k1 with ``stop_a``), in lockstep, over the records
        (``Memory``, ``Wires``, ``Rings``, ``Settings``, ``Logs``) with the formation law
        ``nv``, ``vx``. The group stops early where one of its runs needs the world (a
        silence, a full log), as the batch would there; it marks the instant each run's first
        round of counts ended, and at each instant whether each run is formed."""
        Q, st_i, st_f, st_v, st_b = mem
        net_v, net_i, h_ok = wires
        pred, succ, alive, crashed, verts, vlist, r_star = rings
        fp, ip, windows = settings
        errs, formed, last_bad, last_err, fin_i, fin_f, nfin, ignore, marks = logs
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
    def _pass(runs, nl, k0, k1, stop_a, mem, wires, rings, settings, logs, nv, vx):
        for g in prange(runs.shape[0]):  # the index as int64: prange's is unsigned, and
            # _group would be compiled for both (the parfor's typing sees the signed one)
            _group(np.int64(g), runs, nl, k0, k1, stop_a, mem, wires, rings, settings, logs,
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
        _pass(runs, nl, k0, stop_at, int(stop_a), Memory(Q, st_i, st_f, st_v, st_b),
              Wires(net_v, net_i, h), Rings(*topo_arrays[:5], vlist, topo_arrays[5]),
              Settings(fp, ip, windows),
              Logs(errs, formed if may_stop else np.zeros((1, B), dtype=np.int8), last_bad,
                   last_err, fin_i, fin_f, nfin, ignore, marks), *law_functions(pp_law))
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
