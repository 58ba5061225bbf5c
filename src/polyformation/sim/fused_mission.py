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
law's own two functions, compiled as first-class functions (``robot.jit.law_functions``),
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

import functools
import math

import numpy as np

from ..model import laws
from ..robot.compiled import law_functions
from ..robot.jit import place_function
from . import fused
from .counter_rng import _base, _normal_rows, _uniform_rows, normal, uniform
from .kernel_records import Logs, Memory, Rings, Settings, Wires
from .fused_robot import (_SENT_COUNTING, EVENT_CODES, TRIGGERS, _W, _adopted, _along,
                          _as_heard, _cascade, _cascade_out, _count, _count_events,
                          _echo_step, _follow, _formed, _guard, _lanes,
                          _late_call, _limited, _pack, _pass_token, _restart, _sent,
                          _take_state, _virtual)
from .fused_rule import STRATEGY_CODES, _latest_constants, count_of

__all__ = ["available", "uniform", "normal", "count_of", "TRIGGERS",
           "STRATEGY_CODES"]

# what ended a call
END, E_SET, COUNTS_DONE, SILENT, FORMED, FULL = range(6)

available = fused.available

numba = fused.numba


if fused.available():  # pragma: no branch
    njit, prange, u64 = numba.njit, numba.prange, numba.uint64
    _mid = njit(inline="always", cache=True, error_model="numpy")(laws.midpoint_law)
    _move = njit(inline="always", cache=True, error_model="numpy")(laws.move)

    @njit(inline="always", cache=True, error_model="numpy")
    def _send(s, n, LI, LV, LB, NV, NI, EH, fp, ip):
        """Every robot sends its velocity, versions and token into slot s of the network (a
        counting vertex robot its virtual velocity upstream; in an echo round a vertex robot
        whose downstream chain counts calls its successor; under a law that passes places on,
        its place, hop and step where its chains are counted)."""
        echo = ip[14] == 2
        for i in range(n):
            for w in range(EH.shape[1]):
                vu, vertex = LI[0, i, w], LB[0, i, w]
                EH[i, w] = vertex and (vu & 1) == 1
                (NV[0, s, 0, i, w], NV[0, s, 1, i, w], NV[1, s, 0, i, w],
                 NV[1, s, 1, i, w]) = _sent(echo, vertex, vu, LI[1, i, w], LV[0, 0, i, w],
                                            LV[0, 1, i, w], LV[1, 0, i, w], LV[1, 1, i, w],
                                            fp[3], fp[4])
                NI[0, s, i, w] = LI[1, i, w]
                NI[1, s, i, w] = vu
                NI[2, s, i, w] = LI[15, i, w]
                if ip[16] == 1:  # a law that passes places on
                    _cascade_out(NV, NI, LI, LV, s, i, w)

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
        _send(k % D, n, LI, LV, LB, NV, NI, EH, fp, ip)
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
                ver_p, ver_s, tok_p = LI[13, i, w], LI[14, i, w], LI[16, i, w]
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
                        tok_p = NI[2, s2, p_, w]
                    if oks:
                        svx, svy, age_s, ver_s = nsx, nsy, delay, nvs
                LV[5, 0, i, w], LV[5, 1, i, w] = pvx, pvy
                LV[6, 0, i, w], LV[6, 1, i, w] = svx, svy
                LI[11, i, w], LI[12, i, w] = age_p, age_s
                LI[13, i, w], LI[14, i, w], LI[16, i, w] = ver_p, ver_s, tok_p
                LB[2, i, w] = fresh
                cnt = (LI[0, i, w] & 1) == 1
                LV[7, 0, i, w], LV[7, 1, i, w] = _as_heard(alternate == 1, cnt, age_p, pvx, pvy)
                LV[8, 0, i, w], LV[8, 1, i, w] = _as_heard(alternate == 1, cnt, age_s, svx, svy)
                LI[0, i, w], LI[1, i, w], RS[i, w] = _adopted(  # adopt versions
                    LB[0, i, w], listening, LI[0, i, w], LI[1, i, w], ver_p, ver_s)
                if ip[14] == 1:
                    _pass_token(LI, LB, i, w)
        _sense_vertices(g, k, runs, nl, LI, LF, LV, LB, RS, alive, crashed, vlist, fp, ip,
                        windows, fin_i, fin_f, nfin, any_final)

    @njit(inline="always", cache=True, error_model="numpy")
    def _sense_vertices(g, k, runs, nl, LI, LF, LV, LB, RS, alive, crashed, vlist, fp, ip,
                        windows, fin_i, fin_f, nfin, any_final):
        """Stage A's part of the vertex robots: news (``RS``) restarts a count, a counting
        one measures and may finish (``any_final``: a round ended in that lane)."""
        for w in range(any_final.size):
            any_final[w] = False
        vx0, vy0 = _virtual(fp, ip)
        for j in range(vlist.size):
            i = vlist[j]
            listening = alive[i] and not crashed[i]
            for w in range(any_final.size):
                if RS[i, w]:
                    _restart(LI, LF, LV, i, w, k, 1, vx0, vy0)
                if LB[0, i, w] and (LI[0, i, w] & 1) == 1 and listening:
                    if ip[14] != 0:
                        ended = _count_events(runs[g, w], i, w, k, LI, LF, LV, LB, fp, ip,
                                              fin_i, fin_f, nfin, w < nl[g])
                    else:
                        ended = _count(runs[g, w], i, w, k, LI, LF, LV, LB, fp, ip, windows,
                                       fin_i, fin_f, nfin, w < nl[g])
                    if ended:
                        any_final[w] = True

    @njit(inline="always", cache=True, error_model="numpy")
    def _act(LQ, LI, LV, LB, LF, vnew, EH, RQ, slow, bases, pred, succ, alive, crashed, vlist,
             fp, ip, nv, vx, cp):
        """Stage B of an instant for the lanes of a group: the velocity commands (every
        robot of a counted chain by the midpoint law, every other by the formation law's
        ``nv``, then the vertex robots by its ``vx``; a law that passes places on, ``cp``,
        for both), then the move."""
        n = pred.size
        noise_q, ms, alpha_e, alpha_f, dt = fp[10], fp[6], fp[0], fp[1], fp[7]
        beta = fp[17]
        old_e, old_f = ip[0] == 2, ip[1] == 2
        events, echo, places = ip[14] != 0, ip[14] == 2, ip[16] == 1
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
                vpx, vpy = LV[jv, 0, i, w], LV[jv, 1, i, w]
                if _late_call(echo, cnt, LI[13, i, w]):
                    vpx, vpy = 0.0, 0.0  # a call or a relay's step from a round still on
                if cnt:  # the estimation's law (3)/(16)
                    nx = _mid(LQ[0, i, w], qpx, qsx, vpx, LV[jv + 1, 0, i, w], alpha)
                    ny = _mid(LQ[1, i, w], qpy, qsy, vpy, LV[jv + 1, 1, i, w], alpha)
                else:  # the formation law, whichever is registered
                    nx = nv(LQ[0, i, w], qpx, qsx, LV[0, 0, i, w], vpx, LV[jv + 1, 0, i, w],
                            dt, alpha, beta)
                    ny = nv(LQ[1, i, w], qpy, qsy, LV[0, 1, i, w], vpy, LV[jv + 1, 1, i, w],
                            dt, alpha, beta)
                if events:  # counting by events: robots hold still but for an echo's steps
                    sx, sy = 0.0, 0.0
                    if echo:
                        sx, sy = _echo_step(LI, LV, LB, LF, i, w, cnt, qpx - LQ[0, i, w],
                                            qpy - LQ[1, i, w], qsx - LQ[0, i, w],
                                            qsy - LQ[1, i, w], fp)
                    if cnt and not LB[0, i, w]:
                        nx, ny = sx, sy
                fol = False
                if places:  # a law that passes places on: every robot, the vertex robots too
                    cx, cy, fol = _cascade(LQ, LI, LV, LB, i, w, cnt, qpx, qpy, fp, cp)
                    if fol or not cnt:
                        nx, ny = cx, cy
                if (LB[0, i, w] and not fol) or still:
                    nx, ny = 0.0, 0.0
                vnew[0, i, w], vnew[1, i, w] = _limited(nx, ny, ms)
        if not places:
            _follow(LQ, LI, LV, LB, vnew, RQ, pred, alive, crashed, vlist, fp, ip, vx)
        for i in range(n):  # the move
            moves = alive[i] and not crashed[i]
            for w in range(vnew.shape[2]):
                if moves:
                    LQ[0, i, w] = _move(LQ[0, i, w], LV[0, 0, i, w], dt)
                    LQ[1, i, w] = _move(LQ[1, i, w], LV[0, 1, i, w], dt)
                if echo:  # its own displacement in pulses, for the echo's sensing
                    LF[1, i, w] += _along(LV[0, 0, i, w], LV[0, 1, i, w], fp[3], fp[4], fp[18])
                LV[0, 0, i, w], LV[0, 1, i, w] = vnew[0, i, w], vnew[1, i, w]
        if events:  # an echo round's call and a token round keep their virtual velocity
            return
        for j in range(vlist.size):
            i = vlist[j]
            for w in range(EH.shape[1]):
                if EH[i, w]:
                    LV[1, 0, i, w] = -LV[1, 0, i, w]
                    LV[1, 1, i, w] = -LV[1, 1, i, w]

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
    def _first_round(g, k, runs, nl, LI, LB, vlist, any_final, marks, cut):
        """Mark the runs of group g whose first round of counts ended at instant k (a round
        ended there and no vertex robot counts). Returns whether the group stops here: it
        may (``cut``) and every one of its runs has ended its first round (then marked)."""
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
        if not cut:
            return False
        for w in range(nl[g]):
            if marks[runs[g, w], 0] < 0:
                return False
        for w in range(nl[g]):
            marks[runs[g, w], 3] = k
        return True

    @njit(cache=True, error_model="numpy")
    def _group(g, runs, nl, k0, k1, stop_a, starts, mem, wires, rings, settings, logs, nv,
               vx, cp):
        """The runs of group g (``_W`` lanes, robot i of every lane side by side) from instant
        k0 to k1 (and stage A of k1 with ``stop_a``), in lockstep, over the records
        (``Memory``, ``Wires``, ``Rings``, ``Settings``, ``Logs``) with the formation law
        ``nv``, ``vx`` (or ``cp``, its place function). The group stops early where one of its runs needs the world (a
        silence, a full log), as the batch would there; it marks the instant each run's first
        round of counts ended, and at each instant whether each run is formed. Where the
        pass may be cut short (``ip[15]``) the group stops after the first half of the
        instant at which the last of its runs ended its first round; a group with a start
        (``starts[g] >= 0``) goes on from there, with the second half of that instant."""
        Q, st_i, st_f, st_v, st_b = mem
        net_v, net_i, h_ok = wires
        pred, succ, alive, crashed, verts, vlist, r_star = rings
        fp, ip, windows = settings
        errs, formed, last_bad, last_err, fin_i, fin_f, nfin, ignore, marks, closest = logs
        E_known = ip[10]
        D = ip[7] + 1
        n = pred.size
        F = fin_i.shape[1]
        LQ, vnew = np.empty((2, n, _W)), np.empty((2, n, _W))
        LF = np.empty((st_f.shape[0], n, _W))
        LI = np.empty((st_i.shape[0], n, _W), dtype=np.int64)
        LV = np.empty((st_v.shape[0], 2, n, _W))
        LB = np.empty((st_b.shape[0], n, _W), dtype=np.bool_)
        NV = np.empty((2, D, 2, n, _W))
        NI = np.empty((net_i.shape[0], D, n, _W), dtype=np.int64)
        H = np.empty((D, n, _W), dtype=np.bool_)
        EH, RS = np.zeros((n, _W), dtype=np.bool_), np.zeros((n, _W), dtype=np.bool_)
        slow = np.zeros((n, _W), dtype=np.bool_)
        RU, RN, RQ = np.zeros((2, n, _W)), np.zeros((4, n, _W)), np.zeros((4, n, _W))
        bases = np.zeros(_W, dtype=np.uint64)
        any_final = np.zeros(_W, dtype=np.bool_)
        REL, A, bb = np.empty((n, 2)), np.empty((n + 4, 2)), np.empty(n + 4)  # the filter's
        if starts[g] == -2:  # (resuming a pass: this group ran to its end)
            return
        _lanes(g, runs, nl, True, Q, st_i, st_f, st_v, st_b, net_v, net_i, h_ok, LQ, LI, LF,
               LV, LB, NV, NI, H)
        resumed = starts[g] >= 0
        k = starts[g] if resumed else k0
        if resumed:  # who was counting when the instant's messages went out
            EH[:, :] = LB[_SENT_COUNTING]
        while True:
            s = k % D
            if k - k0 < D:  # the same in every slot once the chunk has filled them
                for i in range(n):
                    for w in range(bases.size):
                        H[s, i, w] = alive[i] and not crashed[i]
            for w in range(bases.size):
                bases[w] = _base(u64(ip[9]), u64(k), u64(runs[g, w]))
            if not resumed:
                if ip[17] != 0:  # each robot checks what it is about to fly
                    _guard(g, runs, nl, LQ, LI, LV, alive, crashed, fp, ip, REL, A, bb, closest)
                _sense(g, k, runs, nl, LI, LF, LV, LB, NV, NI, H, EH, RS, RU, RN, slow, bases,
                       pred, succ, alive, crashed, vlist, fp, ip, windows, fin_i, fin_f, nfin,
                       any_final)
                if E_known == 0 and _first_round(g, k, runs, nl, LI, LB, vlist, any_final,
                                                 marks, ip[15] == 1):
                    LB[_SENT_COUNTING, :, :] = EH
                    break  # (run_chunk goes on from here, or runs the pass again)
            resumed = False
            if k == k1:  # stop_a: the first half of instant k1 only
                break
            _act(LQ, LI, LV, LB, LF, vnew, EH, RQ, slow, bases, pred, succ, alive, crashed,
                 vlist, fp, ip, nv, vx, cp)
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
    def _pass(runs, nl, k0, k1, stop_a, starts, mem, wires, rings, settings, logs, nv, vx, cp):
        for g in prange(runs.shape[0]):  # the index as int64: prange's is unsigned, and
            # _group would be compiled for both (the parfor's typing sees the signed one)
            _group(np.int64(g), runs, nl, k0, k1, stop_a, starts, mem, wires, rings, settings,
                   logs, nv, vx, cp)


def _stop(world, k0: int, k1: int, marks, formed, start_bad) -> tuple[int, int, bool]:
    """Where the batch must stop, from what each run met on its own: ``(instant, code,
    stop_a)``. A silence or a full log stops every run at the top of that instant; the end of
    the first round (the last run's) ends a mission without formation after the first half
    of that instant, or sets the formation's start after it; a formed batch stops there."""
    top = [int(x) for x in marks[:, 1:3].ravel() if x >= 0]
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
    from its start up to that instant. While the first round is on a group stops where its
    runs have all ended it; the groups then go on from there, each from its own instant, to
    the call's end. The random numbers are functions of (instant, run, robot), so a second
    pass repeats the first exactly, and a run does not depend on the group it is stepped
    in."""
    if getattr(world, "fused_done", None) is None:
        world.fused_done = np.full(world.robots.st.vu.shape[0], -1, dtype=np.int64)
    one_pass = _Passes(world, k0, may_stop, ignore).run
    # while the first round is on, a group whose runs have all counted stops there and goes
    # on from there in a second pass; a pass run again from the start after a cut one is
    # checked once more (it may meet a silence the cut one missed, and end earlier)
    out = one_pass(k1, False, cut=world.E is None)
    k, code, stop_a = _stop(world, k0, k1, out[-1], out[8], world.last_bad)
    marks = out[-1]
    cut = bool((marks[:, 3] >= 0).any())
    if cut and code in (END, E_SET, COUNTS_DONE) and (marks[:, 1:3] < 0).all():
        # groups stopped where their runs had counted: each goes on from there to the end
        # of the call (of the batch's first round), unless one meets the world on the way
        out = one_pass(k, stop_a, resume=out)
        if (out[-1][:, 1:3] < 0).all():
            return _take(world, out, k0, k, code, stop_a)
        out = None
    if out is None or stop_a or cut or not _whole(out[-1], k1, k, code):
        while True:
            out = one_pass(k, stop_a)
            again = _stop(world, k0, k, out[-1], out[8], world.last_bad)
            if not cut or again == (k, code, stop_a):
                break
            k, code, stop_a = again
    return _take(world, out, k0, k, code, stop_a)


class _Passes:
    """The kernel's passes over one call of ``run_chunk``: what every pass reads of the world,
    made once; ``run`` makes one pass on the kernel's own copies of the world (which stays as
    it was until ``_take``), or goes on with a pass that groups cut short (``resume``)."""

    def __init__(self, world, k0: int, may_stop: bool, ignore) -> None:
        st, p, net, topo = world.robots.st, world.p, world.net, world.topo
        B, cap = st.vu.shape
        self.world, self.k0, self.may_stop = world, k0, may_stop
        self.fp, self.ip = _params(world, may_stop)
        D = p.delay + 1
        h_ok = getattr(net, "h_ok_runs", None)  # per run, once this backend has run
        self.h_ok = (np.broadcast_to(net.h_ok[:, None, :], (D, B, cap)) if h_ok is None
                     else h_ok)
        groups = -(-B // _W)
        self.runs = np.minimum(np.arange(groups * _W).reshape(groups, _W), B - 1)
        self.nl = np.minimum(B - _W * np.arange(groups), _W).astype(np.int64)
        vlist = np.flatnonzero(st.is_vertex.any(axis=0)).astype(np.int64)
        self.rings = Rings(np.ascontiguousarray(topo.pred), np.ascontiguousarray(topo.succ),
                           np.ascontiguousarray(topo.alive),
                           np.ascontiguousarray(world.crashed),
                           np.asarray(topo.vertices, dtype=np.int64), vlist,
                           np.ascontiguousarray(topo.r_star, dtype=float))
        self.windows = _windows(world.pp.rule, world.pp.delta_e, world.pp.sigma_e, cap)
        self.ignore = np.ascontiguousarray(ignore, dtype=np.bool_)
        self.law = (*law_functions(world.pp.law), place_function(world.pp.law))

    def _fresh(self, stop_at: int):
        world, st, net = self.world, self.world.robots.st, self.world.net
        B, cap = st.vu.shape
        K = max(stop_at - self.k0, 1)
        F = 4 * cap + 16
        return (np.array(world.Q, dtype=float, order="C"), _pack(st),
                np.ascontiguousarray(np.stack([net.hs_v, net.hp_v])),
                np.ascontiguousarray(np.stack([net.hs_ver, net.hp_ver, net.hs_tok])),
                np.array(self.h_ok, order="C"), world.last_bad.copy(),
                world.last_err.astype(float), np.zeros((K if world.history else 1, B)),
                np.zeros((K if self.may_stop else 0, B), dtype=np.int8),
                np.empty((B, F, 6), dtype=np.int64), np.empty((B, F)),  # nfin read
                np.zeros(B, dtype=np.int64), np.array(world.closest, dtype=float),
                np.full((B, 4), -1, dtype=np.int64))  # (marks last: out[-1])

    def run(self, stop_at: int, stop_a: bool, cut: bool = False, resume=None):
        out = self._fresh(stop_at) if resume is None else resume
        (Q, packed, net_v, net_i, h, last_bad, last_err, errs, formed, fin_i, fin_f, nfin,
         closest, marks) = out
        first = marks[self.runs[:, 0], 3]
        starts = (np.full(self.runs.shape[0], -1, dtype=np.int64) if resume is None
                  else np.where(first >= 0, first, -2))
        ip = self.ip.copy()
        ip[15] = int(cut)
        B = Q.shape[0]
        _pass(self.runs, self.nl, self.k0, stop_at, int(stop_a), starts, Memory(Q, *packed),
              Wires(net_v, net_i, h), self.rings, Settings(self.fp, ip, self.windows),
              Logs(errs, formed if self.may_stop else np.zeros((1, B), dtype=np.int8),
                   last_bad, last_err, fin_i, fin_f, nfin, self.ignore, marks, closest),
              *self.law)
        return out


@functools.lru_cache(maxsize=16)
def _windows(rule, delta: float, sigma: int, cap: int) -> np.ndarray:
    """The stopping rule's window for every integer estimate up to ``4 cap + 64`` (the
    kernel's table, which it only reads: the same for every mission with this rule, step and
    ``cap``)."""
    top = 4 * cap + 64
    out = np.array([rule.window(c, delta, sigma) if c >= 1 else np.iinfo(np.int64).max
                    for c in range(top)], dtype=np.int64)
    return out


def _whole(marks, k1: int, k: int, code: int) -> bool:
    """Whether a pass that ran to ``k1`` (each run to its own stop for the world) may be
    taken as it is for a call that ends at ``k`` for ``code``."""
    stopped = np.where(marks[:, 1] >= 0, marks[:, 1], np.where(marks[:, 2] >= 0, marks[:, 2],
                                                                k1))
    return code == END or bool((stopped == k).all())


def _params(world, may_stop: bool) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's float and integer parameters."""
    pp, p = world.pp, world.p
    r1, r2, fb1, logc = _latest_constants(pp.delta_e)
    fp = np.array([pp.alpha_e, pp.alpha_f, pp.delta_e, pp.excitation[0], pp.excitation[1],
                   pp.exc_norm, -1.0 if pp.max_speed is None else pp.max_speed, world.dt,
                   world.tol, pp.rule.band, p.noise_position, p.noise_velocity, p.loss, r1, r2,
                   fb1, logc, pp.beta_f, float(pp.exc @ pp.exc),
                   pp.pulse * float(np.hypot(*pp.exc)), *_safety_params(pp)])
    sigma_f = pp.sigma_f if pp.law.uses_sigma else 1
    ip = np.array([pp.sigma_e, sigma_f, STRATEGY_CODES.get(pp.strategy, 0), pp.smoothing,
                   pp.est_cap, int(pp.alternate), pp.silence, p.delay, pp.rule.min_window,
                   p.seed, int(world.E is not None), int(world.formation is not None),
                   int(may_stop), int(world.history), EVENT_CODES.get(pp.strategy, 0), 0,
                   int(pp.law.cascade is not None),
                   0 if pp.safety is None else 1 if pp.safety.arena is None else 2],
                  dtype=np.int64)
    return fp, ip


def _safety_params(pp) -> list:
    """The safety filter's numbers (``robot.safety.guard``'s): the radius it keeps, the
    square of its sensing radius, the interval and the arena (zeros where there is none)."""
    s = pp.safety
    if s is None:
        return [0.0] * 7
    arena = list(s.arena) if s.arena is not None else [0.0] * 4
    return [float(s.keep), float(s.sensing) ** 2, float(pp.dt), *map(float, arena)]


def _take(world, out, k0: int, k: int, code: int, stop_a: bool):
    """Make the accepted pass the world's state; returns what ``run_chunk`` returns."""
    st, net = world.robots.st, world.net
    (Q, packed, net_v, net_i, h, last_bad, last_err, errs, formed, fin_i, fin_f, nfin, closest,
     marks) = out
    fresh = (world.fused_done < 0) & (marks[:, 0] >= 0)
    world.fused_done[fresh] = marks[fresh, 0]
    world.Q, world.closest = Q, closest
    _take_state(st, *packed)
    net.hs_v, net.hp_v = net_v[0], net_v[1]
    net.hs_ver, net.hp_ver, net.hs_tok = net_i[0], net_i[1], net_i[2]
    net.h_ok_runs = h
    world.last_bad[:] = last_bad
    measured = k - k0 if stop_a else k - k0 - 1
    if world.history and measured > 0:
        world.errors.extend(errs[:measured])
    if measured > 0:
        world.last_err = last_err
    logged = np.arange(fin_i.shape[1])[None] < np.minimum(nfin, fin_i.shape[1])[:, None]
    rows, runs, vals = fin_i[logged], np.nonzero(logged)[0], fin_f[logged]
    order = np.lexsort((rows[:, 1], runs, rows[:, 0]))  # by instant, run, robot
    finals = [(kk, b, i, cnt, val if math.isfinite(val) else None, started, bool(forced),
               TRIGGERS[trig])
              for (kk, i, cnt, started, forced, trig), b, val in
              zip(rows[order].tolist(), runs[order].tolist(), vals[order].tolist())]
    return int(k), int(code), finals
