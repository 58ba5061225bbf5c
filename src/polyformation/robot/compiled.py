"""The robot program for one robot, compiled (numba): ``program.Robot.step`` at a few
microseconds an instant instead of about a hundred, for robot processes and hardware loops.

It is the same program, written for one robot's scalars: ``receive``, ``adopt_versions``,
``estimate`` (the count from the ratio stays ``estimators.estimate_count``, NumPy's logarithm,
and the stopping rule's window stays ``StopRule.window``), ``finish``,
``command`` (the formation laws own functions, ``law_functions``) and ``advance``, every
arithmetic operation in the order ``program`` and
``model.laws`` do them, so that a ``FastRobot`` and a ``program.Robot`` given the same inputs
hold the same memory to the last bit (``tests/test_compiled.py`` drives both in lockstep).
Between instants (``forget``, ``reconfigure``, a phase switch) a ``FastRobot`` hands its memory
to the NumPy program as a ``State`` (``edit``). It counts by the velocity ratio (the paper's
estimators) and by events: tokens (``_tokens``) and the echo (``_echo_count`` and the echo
round in ``_act``). The steps themselves are ``robot.steps``'s (the velocity ratio's
instant) and ``robot.event_steps``'s functions, compiled as they are (``compile_step``): the
ones the mission kernel runs. This module loads a robot's memory, calls them and stores what
they return.

Without numba ``make_robot`` returns the NumPy ``program.Robot``.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np

from ..model.estimators import estimate_count
from ..model.formation_laws import ESTIMATION_LAW
from . import event_steps, steps
from .event_steps import Echo
from .cascade import cascade_one, cascade_sent_one
from .jit import compile_step, law_functions, place_function
from .program import Inbox, Params, Robot, State, outbox

try:  # pragma: no cover - numba is an extra
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["available", "FastRobot", "make_robot", "pack", "unpack", "law_functions",
           "RobotRows"]

#: Float memory: name -> slice in the float vector.
_F = {"V": 0, "virt": 2, "up_r_star": 4, "lockin": 6, "heard": 8, "raw_p": 10, "raw_s": 12,
      "rp_v": 14, "rs_v": 16, "rp_old": 18, "rs_old": 20, "base_p": 23, "base_s": 25,
      "f_out": 28, "s_out": 30}
_LAST_X = 22
_DISP = 27
_NF = 32
#: Integer memory (booleans as 0/1).
_I = ("vu", "vd", "count", "is_vertex", "is_anchor", "nhat", "run", "started", "samples",
      "age_p", "age_s", "rp_ver", "rs_ver", "fresh_p", "tok", "tok_p", "wave_ver", "n_base",
      "stage", "clock", "t_first", "echo", "hit_p", "hit_s", "out_p", "out_s", "hop")
_NI = len(_I)
_INDEX = {name: j for j, name in enumerate(_I)}


def available() -> bool:
    """Whether numba is installed (the compiled program can run).

    Examples
    --------
    >>> isinstance(available(), bool)
    True
    """
    return numba is not None


def pack(st: State) -> tuple[np.ndarray, np.ndarray]:
    """One robot's ``State`` (leading shape ``(1,)``) as a float and an integer vector.

    Examples
    --------
    >>> f, i = pack(State.blank((1,)))
    >>> f.shape, i.shape
    ((32,), (27,))
    """
    f = np.empty(_NF)
    for name, at in _F.items():
        f[at:at + 2] = getattr(st, name)[0]
    f[_LAST_X] = st.last_x[0]
    f[_DISP] = st.disp[0]
    i = np.array([int(getattr(st, name)[0]) for name in _I], dtype=np.int64)
    return f, i


def unpack(f: np.ndarray, i: np.ndarray, trigger: str) -> State:
    """The ``State`` of the vectors ``pack`` made.

    Examples
    --------
    >>> st = State.blank((1,))
    >>> st.V[:] = [1.0, 2.0]
    >>> unpack(*pack(st), "start").V.tolist()
    [[1.0, 2.0]]
    """
    st = State.blank((1,))
    for name, at in _F.items():
        setattr(st, name, f[at:at + 2].reshape(1, 2).copy())
    st.last_x = np.array([f[_LAST_X]])
    st.disp = np.array([f[_DISP]])
    for j, name in enumerate(_I):
        arr = getattr(st, name)
        setattr(st, name, np.array([i[j]], dtype=arr.dtype))
    st.trigger = np.array([trigger], dtype=object)
    return st


def _consts(p: Params) -> np.ndarray:
    sigma_f = p.sigma_f if p.law.uses_sigma else 1
    return np.array([p.alpha_e, p.alpha_f, p.exc[0], p.exc[1], p.exc_norm, p.delta_e,
                     p.rule.band, np.inf if p.max_speed is None else p.max_speed,
                     p.dt, p.beta_f, 0.0, 0.0, 0.0, p.sigma_e, sigma_f,
                     p.smoothing, p.est_cap, p.rule.min_window, float(p.alternate),
                     float(p.until_told), float(p.max_speed is not None), float(p.token),
                     float(p.echo), float(p.exc @ p.exc), p.pulse * float(np.hypot(*p.exc)),
                     float(p.law.cascade is not None)])


if numba is not None:  # pragma: no branch
    _jit = numba.njit(cache=True, error_model="numpy")

    _echo_heard = compile_step(event_steps.echo_heard)
    _echo_round = compile_step(event_steps.echo_round)
    _token_sent = compile_step(event_steps.token_sent)
    _token_count = compile_step(event_steps.token_count)
    _called_by = compile_step(event_steps.called_by)
    _along = compile_step(event_steps.along)
    _sent = compile_step(steps.sent)
    _as_heard = compile_step(steps.as_heard)
    _adopted = compile_step(steps.adopted)
    _demodulated = compile_step(steps.demodulated)
    _in_band = compile_step(steps.in_band)
    _rule_next = compile_step(steps.rule_next)
    _capped_at = compile_step(steps.capped_at)
    _round_count = compile_step(steps.round_count)
    _follows = compile_step(steps.follows)
    _late_call = compile_step(steps.late_call)
    _limited = compile_step(steps.limited)
    _cascade_one = compile_step(cascade_one)
    _cascade_sent_one = compile_step(cascade_sent_one)

    @_jit
    def _restart(f, i, k, c):
        i[5], i[6], i[7], i[8] = -1, 0, k, 0
        f[6], f[7] = 0.0, 0.0
        if c[22] != 0.0:  # an echo round's virtual velocity: none until it calls
            f[2], f[3] = 0.0 * c[2], 0.0 * c[3]
        else:
            f[2], f[3] = c[2], c[3]
        i[18], i[20], i[21], i[16] = 0, -1, 0, 0  # stage, t_first, echo, wave_ver
        f[22] = math.nan

    @numba.njit(inline="always", cache=True, error_model="numpy")
    def _load_echo(f, i):
        return Echo(i[16], f[23], f[24], f[25], f[26], i[17], f[27], i[18], i[19], i[20], i[21],
                    i[22] != 0, i[23] != 0, i[24] != 0, i[25] != 0)

    @numba.njit(inline="always", cache=True, error_model="numpy")
    def _store_echo(m, f, i):
        i[16], i[17], i[18], i[19], i[20], i[21] = (m.wave_ver, m.n_base, m.stage, m.clock,
                                                    m.t_first, m.echo)
        f[23], f[24], f[25], f[26], f[27] = m.base_px, m.base_py, m.base_sx, m.base_sy, m.disp
        i[22], i[23], i[24], i[25] = m.hit_p, m.hit_s, m.out_p, m.out_s

    @_jit
    def _echo_count(f, i, k, est_now, c):
        """The echo's count (``program._event_count``, ``event_steps.echo_heard``), after
        ``adopt_versions``: whether the count is final now; a broken echo starts a new round
        (the next odd version). Returns (final, broken)."""
        m, broken, got = _echo_heard(_load_echo(f, i), est_now, i[11], i[0], f[14], f[15],
                                     c[2], c[3], c[23])
        _store_echo(m, f, i)
        if broken:
            i[0] += 2
            _restart(f, i, k, c)
        if got:
            f[22] = float(i[21])
            i[5] = i[21]
        return got, broken

    @_jit
    def _sense(f, i, k, box, c):
        """``receive``, ``adopt_versions`` and ``estimate`` up to the stopping rule's window
        (the token strategy counts in ``_tokens`` instead).
        ``box``: ok_p, vpx, vpy, ver_p, age_p, ok_s, vsx, vsy, ver_s, age_s, listening, tok_p.
        Returns (news restart, est_now, measured, ratio)."""
        # receive
        f[18], f[19], f[20], f[21] = f[14], f[15], f[16], f[17]
        i[9] += 1
        i[10] += 1
        i[13] = 0
        if box[0] != 0.0:
            f[10], f[11] = box[1], box[2]
            i[9], i[11], i[13], i[15] = int(box[4]), int(box[3]), 1, int(box[11])
        if box[5] != 0.0:
            f[12], f[13] = box[6], box[7]
            i[10], i[12] = int(box[9]), int(box[8])
        alt, cnt = c[18] != 0.0, i[0] % 2 == 1
        f[14], f[15] = _as_heard(alt, cnt, i[9], f[10], f[11])
        f[16], f[17] = _as_heard(alt, cnt, i[10], f[12], f[13])
        # adopt_versions
        listening = box[10] != 0.0
        vertex = i[3] != 0
        i[0], i[1], news = _adopted(vertex, listening, i[0], i[1], i[11], i[12])
        if news:
            _restart(f, i, k, c)
        # estimate: the measurement (its count, estimators.estimate_count, is NumPy's)
        est_now = vertex and i[0] % 2 == 1 and listening
        ratio = math.nan
        measured = est_now and i[13] != 0 and c[21] == 0.0 and c[22] == 0.0
        if measured:
            f[8], f[9], i[8], f[6], f[7], ratio = _demodulated(k, i[9], i[7], f[10], f[11],
                                                               i[8], int(c[15]), f[6], f[7],
                                                               c[4])
        return news, est_now, measured, ratio

    @_jit
    def _tokens(f, i, est_now):
        """The token strategy (``program.sense``'s passing, ``laws.token_law``, and
        ``program._event_count``'s count), after ``adopt_versions``: whether the count of a
        vertex robot is final now."""
        i[14] = _token_sent(i[3] != 0, i[0] % 2 == 1, i[1], i[11], i[0], i[15])
        got = _token_count(est_now, i[11], i[0], i[15])
        if got:
            f[22] = float(i[15])
            i[5] = i[15]
        return got

    @_jit
    def _stop(f, i, k, x, c):
        """``stop_update`` up to the window, by the rule's own step (``_rule_next``, which
        the mission kernel and the phase engine's compiled rule run too) with no window
        table: returns (due: the window decides, near)."""
        f[22] = x
        near = _in_band(x, c[6])
        nh, rn, _, _, _, due = _rule_next(k, near, False, i[5], i[6], False, 0, 0, 0,
                                           int(c[17]), False, 0, 0)
        i[5], i[6] = nh, rn
        return due >= 1, due

    @_jit
    def _act(f, i, k, est_here, est_now, done, q, qp, qs, hold, c, v, est_law, nv, vx, cp):
        """``finish`` (with ``until_told``), ``command`` and ``advance``; the command into
        ``v``; ``est_law``: the estimation's law, ``nv`` and ``vx``: the formation law's
        (``law_functions``), ``cp`` its place function if it passes places on
        (``place_function``). Returns (done, capped) as the program's ``sense`` returns
        them."""
        done, capped = _finish(f, i, k, est_now, done, c)
        _command(f, i, est_here, q, qp, qs, hold, c, v, est_law, nv, vx, cp)
        return done, capped

    @numba.njit(inline="always", cache=True, error_model="numpy")
    def _finish(f, i, k, est_now, done, c):
        """``finish`` (with ``until_told``): the end of the rounds the count or the cap
        ended. Returns (done, capped)."""
        capped = est_now and _capped_at(k, i[7], int(c[16]), done)
        if c[19] != 0.0:
            done = done and i[2] == 0
            capped = capped and i[2] == 0
        if done or capped:
            if c[19] != 0.0:
                if done:
                    i[2] = i[5]
            else:
                i[2] = _round_count(done, i[5], f[22], i[2])
                i[0] += 1
                f[2], f[3] = 0.0, 0.0
        return done, capped

    @numba.njit(inline="always", cache=True, error_model="numpy")
    def _command(f, i, est_here, q, qp, qs, hold, c, v, est_law, nv, vx, cp):
        """``command`` and ``advance``: the velocity command into ``v``."""
        cnt = i[0] % 2 == 1
        old = (int(c[13]) == 2) if cnt else (int(c[14]) == 2)
        vpx, vpy = (f[18], f[19]) if old else (f[14], f[15])
        vsx, vsy = (f[20], f[21]) if old else (f[16], f[17])
        echo = c[22] != 0.0
        if _late_call(echo, cnt, i[11]):  # a call or a relay's step, not a law's
            vpx, vpy = 0.0, 0.0
        law = est_law if cnt else nv
        alpha, beta = (c[0], 0.0) if cnt else (c[1], c[9])
        nx = law(q[0], qp[0], qs[0], f[0], vpx, vsx, c[8], alpha, beta)
        ny = law(q[1], qp[1], qs[1], f[1], vpy, vsy, c[8], alpha, beta)
        vertex, anchor = i[3] != 0, i[4] != 0
        if c[21] != 0.0 and cnt and not vertex:  # counting by tokens: robots hold still
            nx, ny = 0.0, 0.0
        if echo:  # an echo round: robots hold still but for the echo's steps
            called = _called_by(i[12], i[0], f[16], f[17], c[2], c[3], c[23])
            m, pulse, calls = _echo_round(_load_echo(f, i), cnt, vertex, i[0], qp[0] - q[0],
                                          qp[1] - q[1], qs[0] - q[0], qs[1] - q[1], called,
                                          c[2], c[3], c[24])
            _store_echo(m, f, i)
            if calls:
                f[2], f[3] = -c[2], -c[3]
            if cnt and not vertex:
                nx, ny = pulse * c[2], pulse * c[3]
        follow = _follows(vertex, anchor, i[0], i[1], i[2])
        if c[25] != 0.0:  # a law that passes places on (robot.cascade): every robot
            cx, cy, f[28], f[29], i[26], f[30], f[31], follow = _cascade_one(
                vertex, anchor, i[0], i[1], i[2], cnt, f[4], f[5], i[12], f[16], f[17], i[11],
                f[14], f[15], i[15], q[0], q[1], qp[0], qp[1], f[0], f[1], c[8], c[1], cp)
            if follow or not cnt:
                nx, ny = cx, cy
        elif follow:
            m = float(max(i[2], 1))
            lx, ly = f[4] / m, f[5] / m
            nx = vx(q[0], qp[0], f[0], vpx, lx, c[8], c[1], c[9])
            ny = vx(q[1], qp[1], f[1], vpy, ly, c[8], c[1], c[9])
        if (vertex and not follow) or hold:
            nx, ny = 0.0, 0.0
        nx, ny = _limited(nx, ny, c[7] if c[20] != 0.0 else 0.0)
        # advance
        if echo:  # its own displacement in pulses, for the echo's sensing
            f[27] = f[27] + _along(f[0], f[1], c[2], c[3], c[23])
        f[0], f[1] = nx, ny
        if est_here and c[21] == 0.0 and not echo:  # (events keep their virtual velocity)
            f[2], f[3] = -f[2], -f[3]
        v[0], v[1] = nx, ny


class FastRobot:
    """``program.Robot`` with its instant compiled; the same constructor and ``step``, plus
    ``step_raw`` (the inbox as numbers) and ``edit`` (the memory as a ``State``)."""

    def __init__(self, params: Params, **kw) -> None:
        if numba is None:  # pragma: no cover
            raise RuntimeError("FastRobot needs numba (the fast extra)")
        r = Robot(params, **kw)
        self.finals = r.finals
        self.state = r.state
        self.p = params
        _warm()

    # fast reads for a robot process

    @property
    def p(self) -> Params:
        return self._p

    @p.setter
    def p(self, params: Params) -> None:
        self._p = params
        self._c = _consts(params)
        self._laws = (law_functions(ESTIMATION_LAW)[0],
                      *law_functions(params.law), place_function(params.law))

    @property
    def state(self) -> State:
        """A copy of the memory as a ``State`` (assign one to replace it)."""
        return unpack(self.f, self.i, self.trigger)

    @state.setter
    def state(self, st: State) -> None:
        self.f, self.i = pack(st)
        self.trigger = str(st.trigger[0])

    def outbox(self):
        """What this robot sends at this instant (``program.outbox`` of its memory)."""
        return outbox(self.state, self.p)

    @contextmanager
    def edit(self):
        """The memory as a ``State`` to change with the NumPy program; written back after."""
        st = self.state
        yield st
        self.state = st
    def vec(self, name: str) -> tuple[float, float]:
        at = _F[name]
        return float(self.f[at]), float(self.f[at + 1])

    def num(self, name: str):
        if name == "last_x":
            return float(self.f[_LAST_X])
        return int(self.i[_INDEX[name]])

    def step(self, k: int, inbox: Inbox | None, *, q, q_pred, q_succ, listening: bool = True,
             hold: bool = False) -> np.ndarray:
        """``program.Robot.step``."""
        if inbox is None:
            box = np.zeros(12)
        else:
            age_s = inbox.age if inbox.age_s is None else inbox.age_s
            box = np.array([float(inbox.ok_p[0]), *inbox.v_p[0], inbox.ver_p[0],
                            np.asarray(inbox.age).reshape(-1)[0], float(inbox.ok_s[0]),
                            *inbox.v_s[0], inbox.ver_s[0], np.asarray(age_s).reshape(-1)[0], 0.0,
                            np.asarray(inbox.tok_p).reshape(-1)[0]])
        box[10] = float(listening)
        return self.step_raw(k, box, np.asarray(q, float).reshape(2),
                             np.asarray(q_pred, float).reshape(2),
                             np.asarray(q_succ, float).reshape(2), hold)

    def step_raw(self, k: int, box: np.ndarray, q, qp, qs, hold: bool = False) -> np.ndarray:
        """One instant; ``box`` as ``_sense`` reads it."""
        f, i, c = self.f, self.i, self._c
        est_here = i[3] != 0 and i[0] % 2 == 1
        news, est_now, measured, ratio = _sense(f, i, k, box, c)
        if news:
            self.trigger = "news"
        p = self._p
        done = bool(_tokens(f, i, est_now)) if p.token else False
        if p.echo:
            got, broken = _echo_count(f, i, k, est_now, c)
            done = bool(got)
            if broken:
                self.trigger = "echo"
        due = False
        if measured:
            x = float(estimate_count(np.array([ratio]), p.delta_e, p.strategy)[0])
            due, near = _stop(f, i, k, x, c)
        if due:
            win = p.rule.window(int(near), p.delta_e, p.sigma_e)
            if p.smoothing > 1:
                win = win + 3 * p.smoothing
            done = bool(i[6] >= win)
        v = np.empty(2)
        done, capped = _act(f, i, k, est_here, est_now, done, q, qp, qs, hold, c, v,
                            *self._laws)
        if done or capped:
            x = float(f[_LAST_X])
            self.finals.append({"instant": k, "estimate": int(i[2]),
                                "value": x if math.isfinite(x) else None,
                                "started": int(i[7]), "forced": bool(capped),
                                "trigger": self.trigger})
        return v


class RobotRows:
    """Many robots' memory as the compiled robot's rows (``pack``'s layout, one row a robot),
    stepped together on rings over an ideal network (every message arrives at the instant it
    is sent): the compiled ``program.sense`` and ``program.act`` of ``FastRobot``, robot by
    robot, for the counting strategies that count by events (``sim.event_count``'s compiled
    backend). ``n`` robots a ring, rings one after the other.

    Examples
    --------
    >>> st = State.blank((2, 3))
    >>> rows = RobotRows(st, Params.make(delta_e=0.1, dt=1.0, strategy="token"))
    >>> rows.F.shape, rows.get("count").shape
    ((6, 32), (2, 3))
    """

    def __init__(self, st: State, params: Params) -> None:
        self.shape = st.vu.shape
        flat = st.take(np.unravel_index(np.arange(st.vu.size), self.shape))
        N = st.vu.size
        self.F, self.I = np.empty((N, _NF)), np.empty((N, _NI), dtype=np.int64)
        for name, at in _F.items():
            self.F[:, at:at + 2] = getattr(flat, name)
        self.F[:, _LAST_X], self.F[:, _DISP] = flat.last_x, flat.disp
        for j, name in enumerate(_I):
            self.I[:, j] = getattr(flat, name)
        self.p, self.c = params, _consts(params)
        self.laws = (law_functions(ESTIMATION_LAW)[0], *law_functions(params.law),
                     place_function(params.law))
        self.here = np.zeros(N, dtype=np.bool_)

    def get(self, name: str) -> np.ndarray:
        """A field of every robot, in the state's shape (a copy)."""
        if name in _F:
            at = _F[name]
            return self.F[:, at:at + 2].reshape(self.shape + (2,)).copy()
        return self.I[:, _INDEX[name]].reshape(self.shape).copy()

    def sense(self, k: int) -> None:
        """The first half of instant ``k``: send, receive, adopt versions, count, finish."""
        _rows_sense(self.F, self.I, self.shape[-1], k, self.c, self.here)

    def act(self, Q) -> None:
        """The second half: every robot's command from positions ``Q`` (the state's shape,
        plus 2), and advance."""
        _rows_act(self.F, self.I, np.ascontiguousarray(Q).reshape(-1, 2), self.shape[-1],
                  self.c, self.here, *self.laws)


if numba is not None:  # pragma: no branch
    @_jit
    def _rows_sense(F, I, n, k, c, here):
        N = F.shape[0]
        out = np.empty((N, 4))  # what each robot sends: to its successor, its predecessor
        for r in range(N):
            vu, vertex = I[r, 0], I[r, 3] != 0
            here[r] = vertex and vu % 2 == 1
            out[r, 0], out[r, 1], out[r, 2], out[r, 3] = _sent(
                c[22] != 0.0, vertex, vu, I[r, 1], F[r, 0], F[r, 1], F[r, 2], F[r, 3], c[2],
                c[3])
        ver_s, ver_p, tok = I[:, 1].copy(), I[:, 0].copy(), I[:, 14].copy()
        if c[25] != 0.0:  # a law that passes places on: its place, hop and step
            for r in range(N):
                out[r, 0], out[r, 1], out[r, 2], out[r, 3], tok[r] = _cascade_sent_one(
                    I[r, 0], I[r, 1], F[r, 28], F[r, 29], I[r, 26], F[r, 30], F[r, 31],
                    out[r, 0], out[r, 1], out[r, 2], out[r, 3], tok[r])
        box = np.zeros(12)
        for r in range(N):
            b, j = r // n, r % n
            p_, s_ = b * n + (j - 1) % n, b * n + (j + 1) % n
            box[0], box[1], box[2], box[3] = 1.0, out[p_, 0], out[p_, 1], ver_s[p_]
            box[5], box[6], box[7], box[8] = 1.0, out[s_, 2], out[s_, 3], ver_p[s_]
            box[10], box[11] = 1.0, tok[p_]
            f, i = F[r], I[r]
            _, est_now, _, _ = _sense(f, i, k, box, c)
            done = False
            if c[21] != 0.0:
                done = _tokens(f, i, est_now)
            elif c[22] != 0.0:
                done, _ = _echo_count(f, i, k, est_now, c)
            _finish(f, i, k, est_now, done, c)

    @_jit
    def _rows_act(F, I, Q, n, c, here, est, nv, vx, cp):
        v = np.empty(2)
        for r in range(F.shape[0]):
            b, j = r // n, r % n
            p_, s_ = b * n + (j - 1) % n, b * n + (j + 1) % n
            _command(F[r], I[r], here[r], Q[r], Q[p_], Q[s_], False, c, v, est, nv, vx, cp)


_WARM = []


def _warm() -> None:
    """Load (or compile) the instant's code now, on a scratch robot, so that a robot's first
    instant is not its slowest (a clock-driven robot would fall behind its neighbours)."""
    if _WARM:
        return
    _WARM.append(True)
    f, i = pack(State.blank((1,)))
    c = _consts(Params.make(delta_e=0.1, dt=1.0))
    z = np.zeros(2)
    _sense(f, i, 0, np.zeros(12), c)
    _tokens(f, i, False)
    _echo_count(f, i, 0, False, c)
    _stop(f, i, 0, 1.0, c)
    est, nv, vx = law_functions(ESTIMATION_LAW)[0], *law_functions(ESTIMATION_LAW)
    _act(f, i, 0, False, False, False, z, z, z, False, c, np.empty(2), est, nv, vx,
         place_function(ESTIMATION_LAW))


def make_robot(params: Params, **kw):
    """A ``FastRobot`` where numba is installed (any registered formation law, any counting
    strategy), else a ``program.Robot``.

    Examples
    --------
    >>> r = make_robot(Params.make(delta_e=0.1, dt=1.0), counting=True)
    >>> r.num("vu"), r.vec("V")
    (1, (0.0, 0.0))
    """
    if numba is not None:
        return FastRobot(params, **kw)
    return Robot(params, **kw)
