"""The mission kernel's memory and a robot's own steps in it (numba; ``sim.fused_mission``
calls them): the state packed for the kernel and back (``_pack``, ``_take_state``), a group's
lanes filled from it and emptied into it (``_lanes``), a vertex robot following its
predecessor (``_follow``), restarting a count, the velocity
ratio's count and the stopping rule, the counts by events (``token``, ``echo``) and an echo
round's instant, a robot's instant under a law that passes places on (``_cascade``,
``_cascade_out``), the end of a round, a run's vertex error and whether it is formed, and the safety
filter (``_guard``).

The kernel keeps the runs of a group side by side: field ``f`` of robot ``i`` in lane ``w``
is ``LI[f, i, w]`` (integers), ``LV[f, :, i, w]`` (vectors), ``LB[f, i, w]`` (flags) and
``LF[f, i, w]`` (reals), the fields of ``program.State`` named in ``I_FIELDS``, ``V_FIELDS``,
``B_FIELDS`` and ``F_FIELDS`` (the kernel's own scratch fields unnamed). A robot's steps are
``robot.steps``'s (the velocity ratio's instant) and ``robot.event_steps``'s (the counts by
events) functions, compiled as they are (``compile_step``): this module and the kernel only
load a robot's memory, call them and store what they return.

Examples
--------
>>> I_FIELDS.index("tok"), V_FIELDS.index("base_p"), F_FIELDS
(15, 11, ('last_x', 'disp'))
"""

from __future__ import annotations

import math

import numpy as np

from ..robot import cascade as cs
from ..robot import event_steps as es
from ..robot import safety as sf
from ..robot import steps
from ..robot.event_steps import Echo
from . import fused
from .fused_rule import _count_in, _in_band, _rule_next, _window

__all__ = ["I_FIELDS", "V_FIELDS", "B_FIELDS", "F_FIELDS", "EVENT_CODES", "TRIGGERS"]

#: The memory's fields by kind (``program.State``'s names; ``None``: the kernel's scratch).
I_FIELDS = ("vu", "vd", "count", None, None, None, "nhat", "run", "started", "samples",
            "trigger", "age_p", "age_s", "rp_ver", "rs_ver", "tok", "tok_p", "stage", "clock",
            "wave_ver", "t_first", "echo", "n_base", "hop", "stuck", "acted", "blocked")
V_FIELDS = ("V", "virt", "up_r_star", "heard", "lockin", "raw_p", "raw_s", "rp_v", "rs_v",
            "rp_old", "rs_old", "base_p", "base_s", "f_out", "s_out")
B_FIELDS = ("is_vertex", "is_anchor", "fresh_p", "hit_p", "hit_s", "out_p", "out_s", None)
F_FIELDS = ("last_x", "disp")
#: How the kernel counts (its integer parameter ``ip[14]``): by the velocity ratio (0, the
#: paper's estimators) or by events.
EVENT_CODES = {"token": 1, "echo": 2}
#: The reasons a count starts, as the kernel stores them.
TRIGGERS = ("start", "news", "leave", "join", "r_star", "vertices", "echo")
_ECHO_TRIGGER = TRIGGERS.index("echo")
# integer fields
_TOK, _TOK_P, _STAGE, _CLOCK, _WAVE, _T_FIRST, _ECHO, _N_BASE = range(15, 23)
_HOP, _STUCK, _ACTED, _BLOCKED = 23, 24, 25, 26
_BASE_P, _BASE_S, _F_OUT, _S_OUT = 11, 12, 13, 14  # vector fields
_HIT_P, _HIT_S, _OUT_P, _OUT_S = range(3, 7)  # flags
_SENT_COUNTING = 7  # (scratch) who was counting when an instant's messages went out
_DISP = 1                            # real fields
#: Runs stepped side by side by the mission kernel (robot i of each, adjacent in memory).
_W = 8

if fused.available():  # pragma: no branch
    from ..robot.jit import compile_step

    njit = fused.numba.njit
    _token_sent = compile_step(es.token_sent)
    _token_count = compile_step(es.token_count)
    _called_by = compile_step(es.called_by)
    _along = compile_step(es.along)
    _echo_heard = compile_step(es.echo_heard)
    _echo_round = compile_step(es.echo_round)
    _demodulated = compile_step(steps.demodulated)
    _capped_at = compile_step(steps.capped_at)
    _round_count = compile_step(steps.round_count)
    _follows = compile_step(steps.follows)
    _late_call = compile_step(steps.late_call)
    _limited = compile_step(steps.limited)
    _sent = compile_step(steps.sent)
    _as_heard = compile_step(steps.as_heard)
    _adopted = compile_step(steps.adopted)
    _cascade_one = compile_step(cs.cascade_one)
    _cascade_sent_one = compile_step(cs.cascade_sent_one)
    _guard_one = compile_step(sf.guard_one)

    @njit(inline="always", cache=True, error_model="numpy")
    def _guard(g, runs, nl, LQ, LI, LV, alive, crashed, fp, ip, REL, A, bb, closest):
        """Every robot's safety filter at the top of an instant (``robot.safety.guard``), in
        the real lanes of group g: the velocity it is about to fly, against the robots present
        within its sensing radius (a crashed one too), the arena and the limit; a robot of a
        chain being counted and a robot that does not move are left alone. Each run's closest
        pair so far into ``closest``."""
        n = alive.size
        keep, r2, vmax, dt = fp[20], fp[21], fp[6], fp[22]
        arena = fp[23:27] if ip[17] == 2 else fp[23:23]
        for w in range(nl[g]):
            best = math.inf
            for i in range(n):
                if not alive[i]:
                    continue
                m = 0
                px, py = LQ[0, i, w], LQ[1, i, w]
                for j in range(n):
                    if j != i and alive[j]:
                        dx, dy = LQ[0, j, w] - px, LQ[1, j, w] - py
                        d2 = dx * dx + dy * dy
                        if d2 < best:
                            best = d2
                        if d2 <= r2:
                            REL[m, 0], REL[m, 1] = dx, dy
                            m += 1
                if crashed[i] or (LI[0, i, w] & 1) == 1 or (LI[1, i, w] & 1) == 1:
                    continue
                x, y, LI[_STUCK, i, w], act, bl = _guard_one(
                    LV[0, 0, i, w], LV[0, 1, i, w], REL, m, LI[_STUCK, i, w], keep, dt, vmax,
                    px, py, arena, A, bb)
                if act:
                    LI[_ACTED, i, w] += 1
                if bl:
                    LI[_BLOCKED, i, w] += 1
                LV[0, 0, i, w], LV[0, 1, i, w] = x, y
            b = runs[g, w]
            closest[b] = min(closest[b], math.sqrt(best))

    @njit(inline="always", cache=True, error_model="numpy")
    def _cascade(LQ, LI, LV, LB, i, w, cnt, qpx, qpy, fp, cp):
        """A robot's instant under a law that passes places on (``robot.cascade``), with its
        predecessor sensed at ``qpx, qpy`` and the law's place function ``cp``: its place, hop
        and step stored to be sent; returns its command and whether it follows."""
        cx, cy, fx, fy, hop, sx, sy, fol = _cascade_one(
            LB[0, i, w], LB[1, i, w], LI[0, i, w], LI[1, i, w], LI[2, i, w], cnt,
            LV[2, 0, i, w], LV[2, 1, i, w], LI[14, i, w], LV[8, 0, i, w], LV[8, 1, i, w],
            LI[13, i, w], LV[7, 0, i, w], LV[7, 1, i, w], LI[16, i, w], LQ[0, i, w],
            LQ[1, i, w], qpx, qpy, LV[0, 0, i, w], LV[0, 1, i, w], fp[7], fp[1], cp)
        LV[_F_OUT, 0, i, w], LV[_F_OUT, 1, i, w], LI[_HOP, i, w] = fx, fy, hop
        LV[_S_OUT, 0, i, w], LV[_S_OUT, 1, i, w] = sx, sy
        return cx, cy, fol

    @njit(inline="always", cache=True, error_model="numpy")
    def _cascade_out(NV, NI, LI, LV, s, i, w):
        """What a robot sends under a law that passes places on, in slot s: its place and hop
        to its successor, its chain's step to its predecessor, where those chains are
        counted."""
        (NV[0, s, 0, i, w], NV[0, s, 1, i, w], NV[1, s, 0, i, w], NV[1, s, 1, i, w],
         NI[2, s, i, w]) = _cascade_sent_one(
            LI[0, i, w], LI[1, i, w], LV[_F_OUT, 0, i, w], LV[_F_OUT, 1, i, w], LI[_HOP, i, w],
            LV[_S_OUT, 0, i, w], LV[_S_OUT, 1, i, w], NV[0, s, 0, i, w], NV[0, s, 1, i, w],
            NV[1, s, 0, i, w], NV[1, s, 1, i, w], NI[2, s, i, w])

    @njit(inline="always", cache=True, error_model="numpy")
    def _restart(LI, LF, LV, i, w, k, why, virt_x, virt_y):
        LI[6, i, w] = -1      # nhat
        LI[7, i, w] = 0       # run
        LI[8, i, w] = k       # started
        LI[9, i, w] = 0       # samples
        LV[4, 0, i, w] = 0.0  # lockin
        LV[4, 1, i, w] = 0.0
        LV[1, 0, i, w] = virt_x  # virt
        LV[1, 1, i, w] = virt_y
        LI[_STAGE, i, w], LI[_T_FIRST, i, w], LI[_ECHO, i, w], LI[_WAVE, i, w] = 0, -1, 0, 0
        LI[10, i, w] = why    # trigger
        LF[0, i, w] = math.nan   # last_x

    @njit(inline="always", cache=True, error_model="numpy")
    def _virtual(fp, ip):
        """The virtual velocity a count starts with (an echo round's: none)."""
        if ip[14] == 2:
            return 0.0 * fp[3], 0.0 * fp[4]
        return fp[3], fp[4]

    @njit(inline="always", cache=True, error_model="numpy")
    def _load_echo(LI, LV, LB, LF, i, w):
        return Echo(LI[_WAVE, i, w], LV[_BASE_P, 0, i, w], LV[_BASE_P, 1, i, w],
                       LV[_BASE_S, 0, i, w], LV[_BASE_S, 1, i, w], LI[_N_BASE, i, w],
                       LF[_DISP, i, w], LI[_STAGE, i, w], LI[_CLOCK, i, w],
                       LI[_T_FIRST, i, w], LI[_ECHO, i, w], LB[_HIT_P, i, w],
                       LB[_HIT_S, i, w], LB[_OUT_P, i, w], LB[_OUT_S, i, w])

    @njit(inline="always", cache=True, error_model="numpy")
    def _store_echo(m, LI, LV, LB, LF, i, w):
        LI[_WAVE, i, w], LI[_N_BASE, i, w] = m.wave_ver, m.n_base
        LV[_BASE_P, 0, i, w], LV[_BASE_P, 1, i, w] = m.base_px, m.base_py
        LV[_BASE_S, 0, i, w], LV[_BASE_S, 1, i, w] = m.base_sx, m.base_sy
        LF[_DISP, i, w] = m.disp
        LI[_STAGE, i, w], LI[_CLOCK, i, w] = m.stage, m.clock
        LI[_T_FIRST, i, w], LI[_ECHO, i, w] = m.t_first, m.echo
        LB[_HIT_P, i, w], LB[_HIT_S, i, w] = m.hit_p, m.hit_s
        LB[_OUT_P, i, w], LB[_OUT_S, i, w] = m.out_p, m.out_s

    @njit(inline="always", cache=True, error_model="numpy")
    def _pass_token(LI, LB, i, w):
        """The token a robot passes on (after adopting versions)."""
        vu = LI[0, i, w]
        LI[_TOK, i, w] = _token_sent(LB[0, i, w], (vu & 1) == 1, LI[1, i, w], LI[13, i, w],
                                     vu, LI[_TOK_P, i, w])

    @njit(inline="always", cache=True, error_model="numpy")
    def _echo_step(LI, LV, LB, LF, i, w, cnt, rpx, rpy, rsx, rsy, fp):
        """An echo round's instant for one robot (``event_steps.echo_round``), from the
        positions it senses relative to its own; returns the relay's velocity (the caller
        takes it for a robot of a counting chain that is not a vertex robot)."""
        ex, ey, ee = fp[3], fp[4], fp[18]
        vu = LI[0, i, w]
        called = _called_by(LI[14, i, w], vu, LV[8, 0, i, w], LV[8, 1, i, w], ex, ey, ee)
        m, pulse, calls = _echo_round(_load_echo(LI, LV, LB, LF, i, w), cnt, LB[0, i, w], vu,
                                      rpx, rpy, rsx, rsy, called, ex, ey, fp[19])
        _store_echo(m, LI, LV, LB, LF, i, w)
        if calls:
            LV[1, 0, i, w], LV[1, 1, i, w] = -ex, -ey
        return pulse * ex, pulse * ey

    @njit(inline="always", cache=True, error_model="numpy")
    def _follow(LQ, LI, LV, LB, vnew, RQ, pred, alive, crashed, vlist, fp, ip, vx):
        """A vertex robot whose chains are both counted follows its predecessor by the
        formation law's ``vx`` (the others hold, as ``_act`` left them)."""
        noise_q, ms, alpha_f, dt, beta = fp[10], fp[6], fp[1], fp[7], fp[17]
        old_f, echo = ip[1] == 2, ip[14] == 2
        for j in range(vlist.size):  # a vertex robot follows its predecessor, or holds
            i = vlist[j]
            p_ = pred[i]
            still = crashed[i] or not alive[i]
            for w in range(vnew.shape[2]):
                count = LI[2, i, w]
                follow = _follows(LB[0, i, w], LB[1, i, w], LI[0, i, w], LI[1, i, w], count)
                if follow and not still:
                    qpx, qpy = LQ[0, p_, w], LQ[1, p_, w]
                    if noise_q > 0.0:
                        qpx += noise_q * RQ[0, i, w]
                        qpy += noise_q * RQ[1, i, w]
                    jv = 9 if old_f else 7
                    vpx, vpy = LV[jv, 0, i, w], LV[jv, 1, i, w]
                    if _late_call(echo, False, LI[13, i, w]):
                        vpx, vpy = 0.0, 0.0
                    c = max(count, 1)
                    nx = vx(LQ[0, i, w], qpx, LV[0, 0, i, w], vpx, LV[2, 0, i, w] / c, dt,
                            alpha_f, beta)
                    ny = vx(LQ[1, i, w], qpy, LV[0, 1, i, w], vpy, LV[2, 1, i, w] / c, dt,
                            alpha_f, beta)
                    vnew[0, i, w], vnew[1, i, w] = _limited(nx, ny, ms)

    @njit(inline="always", cache=True, error_model="numpy")
    def _end_round(b, i, w, k, done, capped, LI, LF, LV, fin_i, fin_f, nfin, log):
        """``program.finish``: the count taken (the rule's, or the last estimate rounded where
        the cap ended the round), the version on to the next even number, the excitation
        stopped; the round's end to run b's log (``log``)."""
        x = LF[0, i, w]
        LI[2, i, w] = _round_count(done, LI[6, i, w], x, LI[2, i, w])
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

    @njit(cache=True, error_model="numpy")
    def _count(b, i, w, k, LI, LF, LV, LB, fp, ip, windows, fin_i, fin_f, nfin, log):
        """A counting vertex robot measures (demodulated, averaged), applies the stopping
        rule and ends its round when the estimate is final or the round's cap is reached
        (``log``: the round's end goes to run b's log); returns whether the round ended."""
        smoothing, est_cap = ip[3], ip[4]
        done = False
        if LB[2, i, w]:  # fresh
            hx, hy, LI[9, i, w], lx, ly, ratio = _demodulated(
                k, LI[11, i, w], LI[8, i, w], LV[5, 0, i, w], LV[5, 1, i, w], LI[9, i, w],
                smoothing, LV[4, 0, i, w], LV[4, 1, i, w], fp[5])
            LV[3, 0, i, w], LV[3, 1, i, w] = hx, hy
            LV[4, 0, i, w], LV[4, 1, i, w] = lx, ly
            x = _count_in(ratio, ip[2], fp[2], fp[13], fp[14], fp[15], fp[16])
            LF[0, i, w] = x
            near = _in_band(x, fp[9])
            win = _window(windows, near)
            if smoothing > 1 and 1 <= near < windows.size:  # the average lags by about L steps
                win += 3 * smoothing
            nh, rn, _, _, done, _ = _rule_next(k, near, False, LI[6, i, w], LI[7, i, w], False,
                                               np.int64(-1), win, windows.size, ip[8], False,
                                               0, 0)
            LI[7, i, w], LI[6, i, w] = rn, nh
        capped = _capped_at(k, LI[8, i, w], est_cap, done)
        if not (done or capped):
            return False
        _end_round(b, i, w, k, done, capped, LI, LF, LV, fin_i, fin_f, nfin, log)
        return True

    @njit(cache=True, error_model="numpy")
    def _count_events(b, i, w, k, LI, LF, LV, LB, fp, ip, fin_i, fin_f, nfin, log):
        """A counting vertex robot's count by events (``program._event_count``): the token
        its predecessor passed, or its echo's reading (a broken echo starts a new round);
        ends the round when the count is final or the cap is reached. Returns whether the
        round ended."""
        vu = LI[0, i, w]
        if ip[14] == 1:
            got = _token_count(True, LI[13, i, w], vu, LI[_TOK_P, i, w])
            x = LI[_TOK_P, i, w]
        else:
            m, broken, got = _echo_heard(_load_echo(LI, LV, LB, LF, i, w), True,
                                         LI[13, i, w], vu, LV[7, 0, i, w], LV[7, 1, i, w],
                                         fp[3], fp[4], fp[18])
            _store_echo(m, LI, LV, LB, LF, i, w)
            if broken:  # a new round: the next odd version, which the chain adopts
                LI[0, i, w] = vu + 2
                vx, vy = _virtual(fp, ip)
                _restart(LI, LF, LV, i, w, k, _ECHO_TRIGGER, vx, vy)
            x = LI[_ECHO, i, w]
        if got:
            LF[0, i, w] = float(x)
            LI[6, i, w] = x
        capped = _capped_at(k, LI[8, i, w], ip[4], got)
        if not (got or capped):
            return False
        _end_round(b, i, w, k, got, capped, LI, LF, LV, fin_i, fin_f, nfin, log)
        return True

    @njit(inline="always", cache=True, error_model="numpy")
    def _error(LQ, w, verts, r_star):
        """The vertex error of lane w's run (the largest, NaN as NumPy's max has it)."""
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

    @njit(inline="always", cache=True, error_model="numpy")
    def _lanes(g, runs, nl, into, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok, LQ, LI, LF,
               LV, LB, NV, NI, H):
        """Copy the runs of group g into its lanes (``into``), or its real lanes back (lane
        by lane innermost: a run's robots are adjacent in the state, a robot's lanes in the
        group's memory)."""
        n, D = Q.shape[1], H.shape[0]
        nw = _W if into else nl[g]
        for i in range(n):
            for w in range(nw):
                b = runs[g, w]
                if into:
                    LQ[0, i, w], LQ[1, i, w] = Q[b, i, 0], Q[b, i, 1]
                else:
                    Q[b, i, 0], Q[b, i, 1] = LQ[0, i, w], LQ[1, i, w]
        _copy(g, runs, nw, into, st_f, LF)
        _copy(g, runs, nw, into, st_i, LI)
        _copy(g, runs, nw, into, st_b, LB)
        for f in range(LV.shape[0]):
            for a in range(2):
                for i in range(n):
                    for w in range(nw):
                        if into:
                            LV[f, a, i, w] = st_v[f, runs[g, w], i, a]
                        else:
                            st_v[f, runs[g, w], i, a] = LV[f, a, i, w]
        for s in range(D):
            for i in range(n):
                for w in range(nw):
                    b = runs[g, w]
                    if into:
                        H[s, i, w] = h_ok[s, b, i]
                    else:
                        h_ok[s, b, i] = H[s, i, w]
            for a in range(NI.shape[0]):
                for i in range(n):
                    for w in range(nw):
                        if into:
                            NI[a, s, i, w] = net_i[a, s, runs[g, w], i]
                        else:
                            net_i[a, s, runs[g, w], i] = NI[a, s, i, w]
            for a in range(2):
                for c in range(2):
                    for i in range(n):
                        for w in range(nw):
                            if into:
                                NV[a, s, c, i, w] = net_v[a, s, runs[g, w], i, c]
                            else:
                                net_v[a, s, runs[g, w], i, c] = NV[a, s, c, i, w]

    @njit(inline="always", cache=True, error_model="numpy")
    def _copy(g, runs, nw, into, whole, lanes):
        """Fields ``whole[f, b, i]`` of the group's runs into ``lanes[f, i, w]``, or back."""
        for f in range(lanes.shape[0]):
            for i in range(lanes.shape[1]):
                for w in range(nw):
                    if into:
                        lanes[f, i, w] = whole[f, runs[g, w], i]
                    else:
                        whole[f, runs[g, w], i] = lanes[f, i, w]


def _pack(st):
    """The state's arrays stacked by kind, as the kernel reads them."""
    B, cap = st.vu.shape
    st_i = np.zeros((len(I_FIELDS), B, cap), dtype=np.int64)
    codes = {name: c for c, name in enumerate(TRIGGERS)}
    for j, name in enumerate(I_FIELDS):
        if name == "trigger":  # most robots never restarted: "start" (code 0) in one compare
            flat, trig = st.trigger.ravel(), st_i[j].reshape(-1)
            other = np.flatnonzero(flat != TRIGGERS[0])
            trig[other] = [codes[v] for v in flat[other].tolist()]
        elif name is not None:
            st_i[j] = getattr(st, name)
    st_v = np.ascontiguousarray(np.stack([getattr(st, f) for f in V_FIELDS]))
    st_b = np.ascontiguousarray(np.stack([getattr(st, f) if f else np.zeros((B, cap), bool)
                                          for f in B_FIELDS]))
    st_f = np.ascontiguousarray(np.stack([getattr(st, f).astype(float) for f in F_FIELDS]))
    return st_i, st_f, st_v, st_b


def _take_state(st, st_i, st_f, st_v, st_b) -> None:
    """The kernel's output arrays as the state's fields (views: the pass that made them is
    the accepted one, and nothing else holds them)."""
    for j, name in enumerate(I_FIELDS):
        if name == "trigger":
            st.trigger = np.asarray(TRIGGERS, dtype=object)[st_i[j]]
        elif name is not None:
            setattr(st, name, st_i[j])
    for j, name in enumerate(V_FIELDS):
        setattr(st, name, st_v[j])
    for j, name in enumerate(B_FIELDS):
        if name is not None:
            setattr(st, name, st_b[j])
    for j, name in enumerate(F_FIELDS):
        setattr(st, name, st_f[j])
