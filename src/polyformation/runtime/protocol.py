"""One robot's part of the swarm's protocol, without I/O: what it holds of its neighbours,
what a message means and when it is refused, its own message of an instant, the ring's
changes, and one instant of the robot program (``robot.program``) with the phase switch.
``runtime.node.RobotNode`` adds the I/O: the transport, the clocks, waiting and the log (its
hooks ``_report``, ``_event``, ``_replace`` and ``_wait_for``).

The paper's two phases
----------------------
Every robot counts (estimation, with the paper's ``dt`` and gain) until the last vertex robot's
count is final; then all switch to the formation at that same instant. That instant is the one
piece of knowledge no robot has alone: the launcher plays the paper's ground station. Each vertex
robot reports the earliest instant its count can end (``StopRule.remaining``) and then the
instant it ended; the launcher announces "not before ``P``" and, once all have ended, "at
``K``". A robot computes instants before ``P`` freely and waits at ``P``; at ``K`` it takes the
formation's parameters (``start_formation``). After the switch nothing global remains: a leave,
a crash or a join is handled by the neighbours alone, as the mission engine does.

Faults
------
A robot declares a liveliness token and watches its neighbours' tokens. When one vanishes, the
two robots beside it join up: each message carries its sender's own neighbours (ids and roles)
and ``r*``, so each side knows whom to take instead and who inherits a vertex role (the mission
engine's rule: the predecessor if it is not a vertex robot, else the successor). A new robot
joins behind robot ``A`` by asking ``A`` and ``A``'s successor to take it from a given instant.
A neighbour that sends nothing for ``wait_timeout`` seconds ends the robot with exit status 3
and one line saying whom it waited for.
"""

from __future__ import annotations

import math
import sys
import time
from contextlib import contextmanager

import numpy as np

from ..errors import InputError
from ..model import laws
from ..robot import program as prog
from ..robot.compiled import FastRobot, make_robot
from ..robot.program import Inbox, Params
from . import wire
from .transport import Keys

__all__ = ["RobotProtocol", "phase_params"]

def phase_params(sc) -> tuple[Params, Params]:
    """The program's parameters in the estimation phase and after the switch (the formation,
    with the mission engine's re-counting on the formation's clock).

    Examples
    --------
    >>> from polyformation.io.scenario import load_scenario
    >>> est, form = phase_params(load_scenario("triangle-7"))
    >>> est.dt, est.until_told, form.dt, form.alpha_f
    (1.0, True, 0.2, 0.3)
    """
    e, f = sc.estimation, sc.formation
    est = Params.make(delta_e=e.alpha * e.dt, dt=e.dt, strategy=e.strategy, silence=0,
                      until_told=True, est_cap=int(e.max_steps), excitation=e.excitation)
    form = Params.make(delta_e=e.alpha * e.dt, dt=f.dt, dt_e=e.dt, strategy=e.strategy,
                       alpha_f=float(f.alpha), sigma_f=int(f.sigma), smoothing=int(e.smoothing),
                       est_cap=int(e.max_steps), stale_messages=e.stale_messages, silence=0,
                       excitation=e.excitation, law_f=f.law, beta_f=float(f.beta or 0.0))
    return est, form


class _Neighbour:
    """What a robot holds of one neighbour: its id, its messages by instant, the last one."""

    def __init__(self, rid: int) -> None:
        self.id = rid
        self.msgs: dict[int, wire.Instant] = {}
        self.last: wire.Instant | None = None
        self.sub = None
        self.token = None
        self.fifo = False

    def keep(self, msg: wire.Instant) -> bool:
        if msg.step in self.msgs:
            return False
        self.msgs[msg.step] = msg
        if self.last is None or msg.step >= self.last.step:
            self.last = msg
        return True

    def prune(self, k: int) -> None:
        for s in [s for s in self.msgs if s < k - 2]:
            del self.msgs[s]


class RobotProtocol:
    """One robot's protocol state and rules (``runtime.node.RobotNode`` is it with I/O)."""

    def __init__(self, cfg) -> None:
        """``cfg``: a ``runtime.node.NodeConfig`` (the robot's id, the scenario, the swarm's
        name and key, a joiner's place)."""
        self.cfg = cfg
        self.id = cfg.robot
        sc = cfg.scenario
        ring = sc.ring()
        n = ring.n
        self.keys = Keys(cfg.swarm)
        self.p_est, self.p_form = phase_params(sc)
        self.f_steps = int(cfg.formation_steps or sc.formation.max_steps)
        self.tolerance = float(sc.formation.tolerance)
        self.counts = {"sent": 0, "received": 0, "dropped": {}}
        self.lat, self.lat_n, self.lat_max = 0.0, 0, 0.0
        self.P, self.K = 0, None
        self.stop_at = None
        self.start_at = cfg.start_at
        self.reported_bound = -1
        self.reported_final = False
        if cfg.join_after is None:
            if not 0 <= self.id < n:
                raise InputError(f"--id must be in 0..{n - 1} for a ring of {n}, got {self.id}")
            self.q = np.asarray(sc.initial_positions()[self.id], dtype=float).copy()
            vertex = bool(ring.is_vertex[self.id])
            up = np.zeros(2)
            if vertex:
                j = list(ring.vertices).index(self.id)
                up = sc.desired_r_star()[j - 1]
            self.robot = make_robot(self.p_est, vertex=vertex,
                                    anchor=self.id == ring.anchor, counting=True,
                                    r_star_upstream=up)
            self.pred, self.succ = _Neighbour((self.id - 1) % n), _Neighbour((self.id + 1) % n)
            self.phase, self.k = 0, 0
        else:
            self.q = np.zeros(2)
            self.robot = make_robot(self.p_form, version=0)
            self.pred, self.succ = _Neighbour(cfg.join_after), _Neighbour(-1)
            self.phase, self.k = 1, 0
        self._v_old = None
        self._joins: list = []
        self._leaving: list = []  # (instant, id, time): neighbours gone after that instant
        self._seen_finals = 0
        self._joining = cfg.join_after is not None

    # --- the I/O's hooks
    def _report(self, kind: str, step: int, value: int = 0, t: float = 0.0) -> None:
        """Tell the launcher (the ground station) something."""
        raise NotImplementedError

    def _event(self, **entry) -> None:
        """Keep a record of something that happened to this robot."""
        raise NotImplementedError

    def _replace(self, side: str, rid: int) -> None:
        """Robot ``rid`` is the neighbour on ``side`` from now on (a fresh ``_Neighbour``)."""
        raise NotImplementedError

    def _wait_for(self, cond, what, k: int | None = None, timeout: float | None = None) -> None:
        """Handle messages until ``cond()`` holds (or give up: ``_Abort``)."""
        raise NotImplementedError

    def _drop(self, reason: str) -> None:
        d = self.counts["dropped"]
        d[reason] = d.get(reason, 0) + 1

    def _take_state(self, rid: int, payload: bytes, fetched: bool = False) -> None:
        """Check and keep a neighbour's message (``fetched``: asked for, so an instant already
        held or long past is no offence)."""
        if payload == self._poke:
            return
        msg = wire.decode(payload, self.cfg.key)
        if isinstance(msg, str):
            return self._drop(msg)
        if not isinstance(msg, wire.Instant):
            return self._drop("decode")
        nb = self.pred if rid == self.pred.id else self.succ if rid == self.succ.id else None
        if nb is None and msg.sender == rid:
            return  # a former neighbour's, still on its way
        why = wire.check(msg, self.keys.swarm, {rid} if nb is not None else (),
                         None if self._joining else self.k)
        if fetched and (why == "step" or (why is None and msg.step in nb.msgs)):
            return
        if why is not None:
            return self._drop(why)
        if msg.phase == 0 and self.K is not None and msg.step > self.K:
            return self._drop("step")  # an estimation message after the switch is forged
        if not nb.keep(msg):
            if msg != nb.msgs.get(msg.step):  # the same message twice is no offence
                self._drop("duplicate")
            return
        self.counts["received"] += 1
        if msg.sent > 0:
            lat = time.time() - msg.sent
            self.lat += lat
            self.lat_n += 1
            self.lat_max = max(self.lat_max, lat)

    def _take_control(self, payload: bytes) -> None:
        msg = wire.decode(payload, self.cfg.key)
        if isinstance(msg, str):
            return self._drop(msg)
        if not isinstance(msg, wire.Control):
            return self._drop("decode")
        why = wire.check(msg, self.keys.swarm, {-1})
        if why is not None:
            return self._drop(why)
        if msg.kind == "horizon" and self.K is None:
            self.P = max(self.P, msg.step)
        elif msg.kind == "switch" and self.K is None:
            self.K = int(msg.step)
            self.P = max(self.P, self.K)
        elif msg.kind == "stop":
            self.stop_at = int(msg.step)
        elif msg.kind == "start" and self.start_at is None:
            self.start_at = msg.step / 1000.0

    def _message(self, k: int) -> wire.Instant:
        """This instant's message: ``program.outbox`` of this robot, its position and its
        place in the ring."""
        r = self.robot
        vu, vd = r.num("vu"), r.num("vd")
        vertex = bool(r.num("is_vertex"))
        v = r.vec("V")
        pl, sl = self.pred.last, self.succ.last
        p = r.p
        v_succ, v_pred = v, r.vec("virt") if vertex and vu % 2 == 1 else v
        tok = r.num("tok") if p.token else 0
        if p.echo or p.law.cascade is not None:  # the program's own outbox: an echo's call,
            box = r.outbox()                     # a cascade's places
            v_succ, tok = tuple(float(x) for x in box.v_succ[0]), int(box.tok_succ[0])
            v_pred = tuple(float(x) for x in box.v_pred[0])
        return wire.Instant(
            swarm=self.keys.swarm, sender=self.id, step=k, q=tuple(self.q.tolist()),
            phase=self.phase, v_succ=v_succ, v_pred=v_pred, tok=tok,
            ver_succ=vd, ver_pred=vu, pred=self.pred.id, succ=self.succ.id,
            joiner=next((rid for at, rid in self.cfg.join_due if at == k), -1),
            pred_vertex=pl.vertex if pl is not None else False,
            succ_vertex=sl.vertex if sl is not None else False,
            vertex=vertex, anchor=bool(r.num("is_anchor")), up_r_star=r.vec("up_r_star"),
            sent=time.time())

    def _gone(self, rid: int, t: float) -> None:
        """A neighbour's token vanished: join up with the robot beyond it, from the instant
        after the last one it sent (one heard of while this robot still computes an instant
        the neighbour sent takes effect at the next: the same instant however late the news
        comes)."""
        side = "pred" if rid == self.pred.id else "succ" if rid == self.succ.id else None
        if side is None:
            return
        nb = self.pred if side == "pred" else self.succ
        last = nb.last
        if last is not None and last.step >= self._end() - 1:
            return  # it ended with the run
        if last is not None and last.step >= self.k:
            self._leaving.append((last.step + 1, rid, t))
            return
        self._report("fault", self.k, rid, t)
        if last is None:
            self._event(what="gone", robot=rid, instant=self.k, repaired=False)
            raise _Abort(f"robot {self.id}: robot {rid} vanished before it sent anything")
        beyond = last.pred if side == "pred" else last.succ
        if beyond == self.id or beyond < 0:
            raise _Abort(f"robot {self.id}: robot {rid} vanished and the ring is too small to "
                         "close")
        heir = None
        if last.vertex:
            heir = (last.pred if not last.pred_vertex else
                    last.succ if not last.succ_vertex else None)
        with self._rewire(side, beyond, self.k, "leave", heir == self.id) as st:
            if heir == self.id:
                st.up_r_star[:] = last.up_r_star
                st.is_anchor[:] = last.anchor
        self._event(what="gone", robot=rid, instant=self.k, side=side, now=beyond,
                    heir=heir, t=t, repaired=True)

    @contextmanager
    def _rewire(self, side: str, rid: int, k: int, why: str, becomes_vertex: bool = False):
        """Robot ``rid`` is the neighbour on ``side`` from instant ``k`` on: watch it, forget
        the old one, move the chain versions on (``program.forget``, ``reconfigure``, as the
        mission engine does); the memory is yielded for what else changes with it."""
        self._replace(side, rid)
        pc, sc = np.array([side == "pred"]), np.array([side == "succ"])
        with self.robot.edit() as st:
            now_vertex = st.is_vertex | becomes_vertex
            prog.forget(st, pc, "pred")
            prog.forget(st, sc, "succ")
            prog.reconfigure(st, pc, sc, now_vertex, k, why, self.robot.p)
            yield st

    def _take_join(self, payload: bytes) -> None:
        msg = wire.decode(payload, self.cfg.key)
        if isinstance(msg, str):
            return self._drop(msg)
        why = "decode" if not isinstance(msg, wire.Join) else wire.check(msg, self.keys.swarm,
                                                                          None, self.k)
        if why is None and (msg.side not in ("pred", "succ") or msg.sender < 0
                            or msg.sender in (self.id, self.pred.id, self.succ.id)):
            why = "sender"
        if why is not None:
            return self._drop(why)
        self._joins.append(msg)

    def _apply_leaves(self, k: int) -> None:
        """Departures due at instant ``k`` (``_gone``)."""
        due = [x for x in self._leaving if x[0] <= k]
        self._leaving = [x for x in self._leaving if x[0] > k]
        for _, rid, t in due:
            self._gone(rid, t)

    def _apply_joins(self, k: int) -> None:
        """Joins due at instant ``k``: the new robot takes the side it asked for."""
        due = [j for j in self._joins if j.step <= k]
        self._joins = [j for j in self._joins if j.step > k]
        for j in due:
            side = "succ" if j.side == "succ" else "pred"
            with self._rewire(side, j.sender, k, "join"):
                pass
            self._event(what="join", robot=j.sender, instant=k, side=side)

    def _heard(self, msg: wire.Instant, towards_me: str):
        """The velocity, version and token a neighbour's message sends me (``towards_me``: the
        field for its successor or predecessor), as sent once switched if it was sent before
        the switch (``start_formation``: every chain counted, no virtual velocity)."""
        v, ver = (msg.v_succ, msg.ver_succ) if towards_me == "succ" else (msg.v_pred, msg.ver_pred)
        tok = msg.tok if towards_me == "succ" else 0
        if self.phase == 1 and msg.phase == 0:
            v, ver = msg.v_succ, int(prog.counted(ver))
            if self.robot.p.echo and msg.vertex:  # its call ended with the phase
                v = (0.0, 0.0)
            if self.robot.p.law.cascade is not None:  # no place is passed on before it
                v, tok = (0.0, 0.0), 0
        return np.asarray(v, dtype=float), ver, tok

    def _inbox(self, k: int, mp, ms, new_p: bool = True, new_s: bool = True) -> Inbox:
        box = Inbox.one(self._heard(mp, "succ") if new_p and mp is not None else None,
                        self._heard(ms, "pred") if new_s and ms is not None else None,
                        age=0 if mp is None else k - mp.step)
        box.age_s = 0 if ms is None else k - ms.step
        return box

    def _box(self, k: int, mp, ms, new_p: bool, new_s: bool) -> np.ndarray:
        """The inbox as ``compiled.FastRobot.step_raw`` reads it."""
        box = np.zeros(12)
        if new_p and mp is not None:
            v, ver, tok = self._heard(mp, "succ")
            box[0:5] = 1.0, v[0], v[1], ver, k - mp.step
            box[11] = tok
        if new_s and ms is not None:
            v, ver, _ = self._heard(ms, "pred")
            box[5:10] = 1.0, v[0], v[1], ver, k - ms.step
        box[10] = 1.0
        return box

    def _step(self, k: int, mp, ms, new_p: bool = True, new_s: bool = True) -> None:
        """Instant ``k`` with the neighbours' messages ``mp`` and ``ms`` (their positions are
        what this robot senses)."""
        r = self.robot
        self._v_old = v_old = np.array(r.vec("V"))
        qp = self.q if mp is None else np.asarray(mp.q, dtype=float)
        qs = self.q if ms is None else np.asarray(ms.q, dtype=float)
        if isinstance(r, FastRobot):
            r.step_raw(k, self._box(k, mp, ms, new_p, new_s), self.q, qp, qs)
        else:
            r.step(k, self._inbox(k, mp, ms, new_p, new_s), q=self.q, q_pred=qp, q_succ=qs)
        self._finals()
        self._next_q = laws.move(self.q, v_old, self.robot.p.dt)

    def _finals(self) -> None:
        r = self.robot
        while self._seen_finals < len(r.finals):
            f = r.finals[self._seen_finals]
            self._seen_finals += 1
            self._event(what="count", **f, phase=self.phase)
            if self.phase == 0 and not self.reported_final:
                self.reported_final = True
                self._report("final", f["instant"], f["estimate"])

    def _bound(self, k: int) -> None:
        """Report the earliest instant this vertex robot's first count can end."""
        r, p = self.robot, self.robot.p
        if self.phase != 0 or self.reported_final or not r.num("is_vertex"):
            return
        if self.reported_bound - k >= 24:
            return
        need = 1 if p.echo or p.token else int(  # an event may end a count at any instant
            p.rule.remaining(np.array([r.num("nhat")]), np.array([r.num("run")]), p.delta_e,
                             p.sigma_e)[0])
        b = k + max(1, min(need, p.rule.min_window - 1))
        b = min(b, r.num("started") + p.est_cap)
        if b > self.reported_bound and self.reported_bound - k < 24:
            self.reported_bound = b
            self._report("bound", k, b)

    def _switch(self, k: int) -> None:
        """The paper's phase switch at instant ``k``: counts taken, every chain counted, the
        formation's parameters."""
        with self.robot.edit() as st:
            if st.is_vertex[0] and st.count[0] < 1:
                x = float(st.last_x[0])
                st.count[:] = max(1, int(round(x)) if math.isfinite(x) else 1)
            st.vu[:] = st.vd[:] = prog.counted(st.vu)
            st.virt[:] = 0.0
            if self.succ.last is not None and self.succ.last.vertex:
                st.raw_s[:] = st.rs_v[:] = 0.0
            count = int(st.count[0])
        self.robot.p = self.p_form
        self.phase = 1
        self._event(what="switch", instant=k, count=count)

    def _both(self, k: int) -> bool:
        if self._leaving:
            self._apply_leaves(k)
        if self._joins:
            self._apply_joins(k)
        if self._join_pending(k) is not None:
            return False
        return k in self.pred.msgs and k in self.succ.msgs

    def _join_pending(self, k: int) -> int | None:
        """The robot that joins beside this one at instant ``k`` and has not been taken yet:
        one the launcher said would join behind it, or the one its predecessor's message of
        ``k`` names. In lockstep the instant waits for it, so a join takes effect at exactly
        its instant."""
        for at, rid in self.cfg.join_due:
            if at == k and self.succ.id != rid:
                return rid
        mp = self.pred.msgs.get(k)
        if mp is not None and mp.joiner >= 0 and mp.joiner not in (self.pred.id, self.id):
            return mp.joiner
        return None

    def _missing(self, k: int) -> str:
        joiner = self._join_pending(k)
        if joiner is not None:
            return f"robot {joiner}, which joins beside this one at instant {k}"
        who = [nb.id for nb in (self.pred, self.succ) if k not in nb.msgs]
        text = f"robot {who[0]}'s instant {k}" if who else f"instant {k}"
        return text + "".join(f" and robot {r}'s" for r in who[1:])

    def _end(self) -> int:
        ends = [] if self.K is None else [self.K + self.f_steps]
        if self.stop_at is not None:
            ends.append(self.stop_at)
        return min(ends) if ends else sys.maxsize

    def _estimation_instant(self, k: int, mp, ms) -> None:
        """An instant before the switch; at ``P`` and beyond, wait for the launcher's word on
        whether the switch is here (the instant is computed as estimation first, and undone if
        it is the switch)."""
        gate = self.K is None and k >= self.P
        here = gate or k == self.K  # the estimate of this instant is logged even then
        snap = self.robot.state.take(slice(None)) if here else None
        self._step(k, mp, ms)
        self._bound(k)
        if gate:
            self._wait_for(lambda: self.K is not None or self.P > k,
                           lambda: f"the launcher's word on the phase switch at instant {k}")
        if here and self.K == k:
            trial = self.robot.state
            snap.count[:], snap.last_x[:], snap.lockin[:] = trial.count, trial.last_x, trial.lockin
            self.robot.state = snap
            self._switch(k)
            self._step(k, mp, ms)


class _Abort(Exception):
    """The robot cannot go on (the message says why)."""
