"""One robot as its own process: the robot program (``robot.program``) over Zenoh.

A robot knows its id, its two ring neighbours' ids, whether it is a vertex robot (and then the
``r*`` of the chain that ends at it, and whether it is the anchor) and its own body's position.
Everything else it learns from messages (``runtime.wire``): each instant it publishes one message
on its own key and reads its two neighbours' keys, and nothing else.

Time
----
*Lockstep* (the default): a robot computes instant ``k`` only when it holds both neighbours'
instant-``k`` messages, so a run is deterministic. *Rate* (``rate_hz``): instant ``k`` is
computed at ``start_at + k / rate_hz`` on the wall clock with whatever arrived; a message that
is not of that instant is handed to the program with its age, and the stale-message policy acts.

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

Every instant is appended to the robot's log (``LOG_COLUMNS``, float64), so that what a robot
did survives it, even a ``SIGKILL``.
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..interrupts import raise_interrupt
from ..model import laws
from ..robot import program as prog
from . import wire
from ..robot.compiled import FastRobot, make_robot
from ..robot.program import Inbox, Params
from .transport import Keys, Mailbox, open_session, require_zenoh

__all__ = ["NodeConfig", "RobotNode", "LOG_COLUMNS", "phase_params", "read_log", "die_with_parent"]

#: One row of a robot's log per instant: the instant, the phase (0 estimation, 1 formation),
#: position and velocity at the start of the instant, role, the last real-valued estimate and
#: measured ratio (vertex robots), its count, its chain versions and its neighbours.
LOG_COLUMNS = ("step", "phase", "qx", "qy", "vx", "vy", "vertex", "anchor", "value", "ratio",
               "count", "vu", "vd", "pred", "succ")
HISTORY = 2 * wire.STEP_WINDOW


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


@dataclass
class NodeConfig:
    """What one robot process is told."""

    swarm: str
    robot: int
    scenario: object
    listen: str | None = None
    connect: list = field(default_factory=list)
    key: bytes | None = None
    zenoh_config: str | None = None
    log_dir: str | None = None
    rate_hz: float | None = None
    start_at: float | None = None
    formation_steps: int | None = None
    join_after: int | None = None
    #: with ``join_after``: the instant (from the start) at which this robot joins
    join_at: int = 0
    wait_timeout: float = 10.0
    #: how long to wait at start-up for the neighbours to appear [s] (``None``: wait_timeout)
    startup_timeout: float | None = None
    #: lockstep: stop before instant ``halt_at`` and wait to be killed (a kill that takes
    #: effect at exactly that instant)
    halt_at: int | None = None
    #: ``(instant, id)`` pairs: robot ``id`` joins behind this one at that instant; hold
    #: there for it (lockstep)
    join_due: tuple = ()
    bare: bool = False

    @property
    def startup_s(self) -> float:
        return self.wait_timeout if self.startup_timeout is None else self.startup_timeout


class _Neighbour:
    """What a robot holds of one neighbour: its id, its messages by instant, the last one."""

    def __init__(self, rid: int) -> None:
        self.id = rid
        self.msgs: dict[int, wire.State] = {}
        self.last: wire.State | None = None
        self.sub = None
        self.token = None
        self.fifo = False

    def keep(self, msg: wire.State) -> bool:
        if msg.step in self.msgs:
            return False
        self.msgs[msg.step] = msg
        if self.last is None or msg.step >= self.last.step:
            self.last = msg
        return True

    def prune(self, k: int) -> None:
        for s in [s for s in self.msgs if s < k - 2]:
            del self.msgs[s]


class RobotNode:
    """One robot process (``run`` returns its exit status)."""

    def __init__(self, cfg: NodeConfig) -> None:
        self.cfg = cfg
        self.id = cfg.robot
        sc = cfg.scenario
        ring = sc.ring()
        n = ring.n
        self.keys = Keys(cfg.swarm)
        self.p_est, self.p_form = phase_params(sc)
        self.f_steps = int(cfg.formation_steps or sc.formation.max_steps)
        self.tolerance = float(sc.formation.tolerance)
        self.box = Mailbox()
        self.counts = {"sent": 0, "received": 0, "dropped": {}}
        self.lat, self.lat_n, self.lat_max = 0.0, 0, 0.0
        self.history: deque = deque(maxlen=HISTORY)
        self.events: list[dict] = []
        self.P, self.K = 0, None
        self.stop_at = None
        self.start_at = cfg.start_at
        self.launcher_gone = False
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
            self.robot = self._make(self.p_est, vertex=vertex, anchor=self.id == ring.anchor,
                               counting=True, r_star_upstream=up)
            self.pred, self.succ = _Neighbour((self.id - 1) % n), _Neighbour((self.id + 1) % n)
            self.phase, self.k = 0, 0
        else:
            self.q = np.zeros(2)
            self.robot = self._make(self.p_form, version=0)
            self.pred, self.succ = _Neighbour(cfg.join_after), _Neighbour(-1)
            self.phase, self.k = 1, 0
        self.log_fd = None
        self._v_old = None
        self._seen: set = set()
        self._joins: list = []
        self._seen_finals = 0
        self._poke = b"poke:" + os.urandom(16)
        self._closing = threading.Event()
        self.late = 0
        self._joining = cfg.join_after is not None

    # --- the session
    def _open(self) -> None:
        cfg = self.cfg
        self.zenoh = require_zenoh()
        self.session = open_session(cfg.listen, cfg.connect, cfg.zenoh_config)
        s, keys = self.session, self.keys
        z = self.zenoh
        block, reliable = z.CongestionControl.BLOCK, z.Reliability.RELIABLE
        # a neighbour that stops reading must not stop this robot: what cannot be sent is
        # dropped (and asked for again by the neighbour, from this robot's recent history)
        self.pub = s.declare_publisher(keys.robot(self.id), express=True,
                                       congestion_control=z.CongestionControl.DROP,
                                       reliability=reliable)
        self.rep = s.declare_publisher(keys.report, congestion_control=block,
                                       reliability=reliable)
        self.subs = [s.declare_subscriber(keys.control, lambda x: self._event_in(
                         ("control", None, x.payload.to_bytes()))),
                     s.declare_subscriber(keys.join(self.id), lambda x: self._event_in(
                         ("join", None, x.payload.to_bytes()))),
                     s.declare_queryable(keys.robot(self.id), self._answer),
                     s.liveliness().declare_subscriber(keys.alive("launcher"), self._launcher)]
        for nb in (self.pred, self.succ):
            if nb.id >= 0:
                self._watch(nb)
        self.token = s.liveliness().declare_token(keys.alive(self.id))
        self._watchdog = threading.Thread(target=self._tick, daemon=True)
        self._watchdog.start()

    # --- waking the robot
    # A neighbour's messages come through a Zenoh FIFO channel that the robot reads itself
    # (a Python callback per message costs a thread hand-over each); anything else (tokens,
    # the launcher, joins) comes through callbacks into the mailbox, and wakes a robot that
    # waits on a channel by a "poke": a payload put on that neighbour's key for this session
    # only, known to this process alone. A watchdog pokes every quarter second, so that no
    # wait outlasts its bound.
    def _event_in(self, item) -> None:
        self.box.put(item)
        self._poke_now()

    def _poke_now(self) -> None:
        for rid in (self.pred.id, self.succ.id):
            if rid >= 0:
                try:
                    self.session.put(self.keys.robot(rid), self._poke,
                                     allowed_destination=self.zenoh.Locality.SESSION_LOCAL)
                except Exception:  # the session is closing
                    return

    def _tick(self) -> None:
        while not self._closing.wait(0.25):
            self._poke_now()

    def _answer(self, query) -> None:
        payloads = _copy(self.history)
        for payload in payloads:
            query.reply(self.keys.robot(self.id), payload)

    def _launcher(self, sample) -> None:
        if sample.kind == self.zenoh.SampleKind.DELETE:
            self._event_in(("launcher", None, None))

    def _watch(self, nb: _Neighbour) -> None:
        """Subscribe to a neighbour's messages and its liveliness token."""
        rid = nb.id
        if self.cfg.rate_hz:  # a clock-driven robot never waits on a channel: callbacks
            nb.sub = self.session.declare_subscriber(
                self.keys.robot(rid), lambda x: self.box.put(("msg", rid, x.payload.to_bytes())))
            nb.fifo = False
        else:
            nb.sub = self.session.declare_subscriber(self.keys.robot(rid),
                                                     self.zenoh.handlers.FifoChannel(4096))
            nb.fifo = True
        kind_delete = self.zenoh.SampleKind.DELETE

        def alive(sample, rid=rid):
            gone = sample.kind == kind_delete
            self._event_in(("gone" if gone else "here", rid, time.time()))

        nb.token = self.session.liveliness().declare_subscriber(self.keys.alive(rid), alive,
                                                                 history=True)

    def _unwatch(self, nb: _Neighbour) -> None:
        for h in (nb.sub, nb.token):
            if h is not None:
                try:
                    h.undeclare()
                except Exception:  # already gone with its session
                    pass
        nb.sub = nb.token = None

    def _fetch(self, nb: _Neighbour) -> None:
        """A new neighbour's recent messages (its queryable), for instants sent before we
        subscribed."""
        replies = self.session.get(self.keys.robot(nb.id), timeout=0.5,
                                   consolidation=self.zenoh.ConsolidationMode.NONE)
        for r in replies:
            if r.ok is not None:
                self._take_state(nb.id, r.ok.payload.to_bytes(), fetched=True)

    # --- messages in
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
        if not isinstance(msg, wire.State):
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

    def _drain(self) -> bool:
        """Take every neighbour message waiting in the channels; whether there was one."""
        got = False
        for nb in (self.pred, self.succ):
            while nb.sub is not None and nb.fifo:
                sample = nb.sub.try_recv()
                if sample is None:
                    break
                got = True
                self._take_state(nb.id, sample.payload.to_bytes())
        return got

    def _pump(self, timeout: float, wait_on: _Neighbour | None = None) -> None:
        """Handle what arrived; if nothing has, wait: on ``wait_on``'s channel (until a message
        or a poke), else up to ``timeout`` s on the mailbox (in short naps, reading the
        channels in between)."""
        got = self._events(0) | self._drain()
        if got or not timeout:
            return
        if wait_on is not None and wait_on.sub is not None and wait_on.fifo:
            sample = wait_on.sub.recv()
            self._take_state(wait_on.id, sample.payload.to_bytes())
        else:
            self._events(timeout)
        self._events(0)
        self._drain()

    def _events(self, timeout: float) -> bool:
        items = self.box.take(timeout)
        for kind, rid, data in items:
            if kind == "msg":
                self._take_state(rid, data)
            elif kind == "control":
                self._take_control(data)
            elif kind == "join":
                self._take_join(data)
            elif kind == "gone":
                self._gone(rid, data)
            elif kind == "here":
                self._seen.add(rid)
            elif kind == "launcher":
                self.launcher_gone = True
        return bool(items)

    # --- messages out
    def _message(self, k: int) -> wire.State:
        """This instant's message: ``program.outbox`` of this robot, its position and its
        place in the ring."""
        r = self.robot
        vu, vd = r.num("vu"), r.num("vd")
        vertex = bool(r.num("is_vertex"))
        v = r.vec("V")
        pl, sl = self.pred.last, self.succ.last
        p = r.p
        v_succ = v
        if p.echo:  # the program's own outbox: a counting vertex robot calls its successor
            v_succ = tuple(float(x) for x in r.outbox().v_succ[0])
        return wire.State(
            swarm=self.keys.swarm, sender=self.id, step=k, q=tuple(self.q.tolist()),
            phase=self.phase, v_succ=v_succ,
            v_pred=r.vec("virt") if vertex and vu % 2 == 1 else v,
            tok=r.num("tok") if p.token else 0,
            ver_succ=vd, ver_pred=vu, pred=self.pred.id, succ=self.succ.id,
            joiner=next((rid for at, rid in self.cfg.join_due if at == k), -1),
            pred_vertex=pl.vertex if pl is not None else False,
            succ_vertex=sl.vertex if sl is not None else False,
            vertex=vertex, anchor=bool(r.num("is_anchor")), up_r_star=r.vec("up_r_star"),
            sent=time.time())

    def _publish(self, k: int) -> None:
        payload = wire.encode(self._message(k), self.cfg.key)
        self.history.append(payload)
        self.pub.put(payload)
        self.counts["sent"] += 1

    def _report(self, kind: str, step: int, value: int = 0, t: float = 0.0) -> None:
        msg = wire.Report(swarm=self.keys.swarm, sender=self.id, step=int(step), kind=kind,
                          value=int(value), t=t)
        self.rep.put(wire.encode(msg, self.cfg.key))

    def _event(self, **entry) -> None:
        self.events.append(entry)
        self._write_json("events.jsonl", entry, append=True)

    def _write_json(self, suffix: str, obj, append: bool = False) -> None:
        if self.cfg.log_dir is None:
            return
        path = Path(self.cfg.log_dir) / f"robot-{self.id}.{suffix}"
        with open(path, "a" if append else "w") as fh:
            fh.write(json.dumps(obj) + "\n")

    def _make(self, params, **kw):
        """The compiled program (``FastRobot``, any formation law) where numba is installed
        and the strategy counts by the velocity ratio, else the NumPy one."""
        return make_robot(params, **kw)

    def _log(self, k: int) -> None:
        if self.log_fd is None:
            return
        r = self.robot
        measured = self.p_est if self.K is None or k <= self.K else self.p_form
        lx, ly = r.vec("lockin")
        vertex = r.num("is_vertex")
        ratio = math.sqrt(lx * lx + ly * ly) / measured.exc_norm if vertex else math.nan
        v = r.vec("V") if self._v_old is None else self._v_old
        row = np.array([k, self.phase, self.q[0], self.q[1], v[0], v[1], vertex,
                        r.num("is_anchor"), r.num("last_x"), ratio, r.num("count"),
                        r.num("vu"), r.num("vd"), self.pred.id, self.succ.id], dtype=float)
        os.write(self.log_fd, row.tobytes())
        self._v_old = None

    # --- the ring changes
    def _gone(self, rid: int, t: float) -> None:
        """A neighbour's token vanished: join up with the robot beyond it."""
        side = "pred" if rid == self.pred.id else "succ" if rid == self.succ.id else None
        if side is None:
            return
        nb = self.pred if side == "pred" else self.succ
        last = nb.last
        if last is not None and last.step >= self._end() - 1:
            return  # it ended with the run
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

    def _replace(self, side: str, rid: int) -> None:
        old = self.pred if side == "pred" else self.succ
        self._unwatch(old)
        nb = _Neighbour(rid)
        if side == "pred":
            self.pred = nb
        else:
            self.succ = nb
        self._watch(nb)
        self._fetch(nb)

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

    def _apply_joins(self, k: int) -> None:
        """Joins due at instant ``k``: the new robot takes the side it asked for."""
        due = [j for j in self._joins if j.step <= k]
        self._joins = [j for j in self._joins if j.step > k]
        for j in due:
            side = "succ" if j.side == "succ" else "pred"
            with self._rewire(side, j.sender, k, "join"):
                pass
            self._event(what="join", robot=j.sender, instant=k, side=side)

    # --- one instant
    def _heard(self, msg: wire.State, towards_me: str):
        """The velocity, version and token a neighbour's message sends me (``towards_me``: the
        field for its successor or predecessor), as sent once switched if it was sent before
        the switch (``start_formation``: every chain counted, no virtual velocity)."""
        v, ver = (msg.v_succ, msg.ver_succ) if towards_me == "succ" else (msg.v_pred, msg.ver_pred)
        tok = msg.tok if towards_me == "succ" else 0
        if self.phase == 1 and msg.phase == 0:
            v, ver = msg.v_succ, int(prog.counted(ver))
            if self.robot.p.echo and msg.vertex:  # its call ended with the phase
                v = (0.0, 0.0)
        return np.asarray(v, dtype=float), ver, tok

    def _inbox(self, k: int, mp, ms, new_p: bool = True, new_s: bool = True) -> Inbox:
        box = Inbox.one(self._heard(mp, "succ") if new_p and mp is not None else None,
                        self._heard(ms, "pred") if new_s and ms is not None else None,
                        age=0 if mp is None else k - mp.step)
        box.age_s = 0 if ms is None else k - ms.step
        return box

    def _box(self, k: int, mp, ms, new_p: bool, new_s: bool) -> np.ndarray:
        """The inbox as ``compiled.FastRobot.step_raw`` reads it."""
        box = np.zeros(11)
        if new_p and mp is not None:
            v, ver, _ = self._heard(mp, "succ")
            box[0:5] = 1.0, v[0], v[1], ver, k - mp.step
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


    # --- waiting, with a bound
    def _wait_for(self, cond, what, k: int | None = None, timeout: float | None = None) -> None:
        """Handle messages until ``cond()``; after a second say what this robot waits for, after
        ``wait_timeout`` give up (``_Abort``). Waiting for instant ``k``, every half second it
        asks the neighbours that lack it for their recent messages (one lost on the way)."""
        t0 = time.monotonic()
        warned = False
        asked = t0
        while not cond():
            if time.monotonic() - asked > 0.5:
                asked = time.monotonic()
                if k is not None:
                    for nb in (self.pred, self.succ):
                        if k not in nb.msgs:
                            self.counts["asked"] = self.counts.get("asked", 0) + 1
                            self._fetch(nb)
                else:  # perhaps an announcement was lost
                    self._control_now()
            if self.launcher_gone:
                raise _Abort(f"robot {self.id}: the launcher is gone; stopping")
            waited = time.monotonic() - t0
            if waited > (timeout or self.cfg.wait_timeout):
                raise _Abort(f"robot {self.id}: waited {waited:.1f} s for {what()}; giving up")
            if waited > 1.0 and not warned:
                warned = True
                print(f"robot {self.id}: waiting for {what()} ({waited:.1f} s so far)",
                      file=sys.stderr, flush=True)
            wait_on = None
            if k is not None:
                wait_on = self.pred if k not in self.pred.msgs else self.succ
            self._pump(0.05, wait_on)

    def _both(self, k: int) -> bool:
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

    # --- the loops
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

    def _halt(self, k: int) -> None:
        """A kill in lockstep: take no part in instant ``k`` or later; tell the launcher and
        wait for its ``SIGKILL``."""
        self._report("halted", k)
        self._event(what="halted", instant=k)
        t0 = time.monotonic()
        while not self.launcher_gone:
            if time.monotonic() - t0 > self.cfg.wait_timeout:
                raise _Abort(f"robot {self.id}: halted at instant {k} and was not killed "
                             f"within {self.cfg.wait_timeout:g} s")
            self._pump(0.05)
        raise _Abort(f"robot {self.id}: the launcher is gone; stopping")

    def _lockstep(self) -> None:
        k = self.k
        if k == self.cfg.halt_at:
            self._halt(k)
        self._publish(k)
        first = k
        while True:
            # the first instant waits for the whole ring to be up, as start-up does
            self._wait_for(lambda: self._both(k), lambda: self._missing(k), k,
                           timeout=self.cfg.startup_s if k == first else None)
            mp, ms = self.pred.msgs[k], self.succ.msgs[k]
            if self.phase == 0:
                self._estimation_instant(k, mp, ms)
            else:
                self._step(k, mp, ms)
            self._log(k)
            self.q = self._next_q
            self.pred.prune(k)
            self.succ.prune(k)
            k = self.k = k + 1
            self._started(k)
            if k >= self._end():
                return self._log(k)
            if k == self.cfg.halt_at:
                self._halt(k)
            self._publish(k)
            self._pump(0)

    def _started(self, k: int) -> None:
        """Note when the first instant is done (rounds per second count from there: before it,
        a robot waits for the last one to start)."""
        if self._t_start is None:
            self._t_start, self._k_start = time.time(), k
            self._cpu_start = time.process_time()

    def _latest(self, nb: _Neighbour, k: int):
        steps = [s for s in nb.msgs if s <= k]
        return nb.msgs[max(steps)] if steps else nb.last if (nb.last and nb.last.step <= k) else None

    def _rate(self) -> None:
        """Instants on the wall clock: instant ``k`` at ``start_at + k / rate_hz``, with the
        latest messages (new ones are handed over with their age)."""
        h = 1.0 / self.cfg.rate_hz
        self._wait_for(lambda: self.start_at is not None,
                       lambda: "the launcher's time of instant 0", timeout=self.cfg.startup_s)
        t0 = self.start_at
        self._t_start, self._k_start = max(time.time(), t0 + self.k * h), self.k
        self._cpu_start = time.process_time()
        k = self.k
        used = {"p": -1, "s": -1}
        self._publish(k)
        while True:
            while time.time() < t0 + k * h:
                self._pump(max(0.0, min(0.01, t0 + k * h - time.time())))
                self._apply_joins(k)
            if self.launcher_gone:
                raise _Abort(f"robot {self.id}: the launcher is gone; stopping")
            mp, ms = self._latest(self.pred, k), self._latest(self.succ, k)
            new_p = mp is not None and mp.step > used["p"]
            new_s = ms is not None and ms.step > used["s"]
            self.late += (mp is None or mp.step != k) + (ms is None or ms.step != k)
            used["p"] = mp.step if new_p else used["p"]
            used["s"] = ms.step if new_s else used["s"]
            if self.phase == 0 and self.K is not None and k == self.K:
                self._switch(k)
            self._step(k, mp, ms, new_p, new_s)
            if self.phase == 0:
                self._bound(k)
            self._log(k)
            self.q = self._next_q
            self.pred.prune(k)
            self.succ.prune(k)
            k = self.k = k + 1
            if k >= self._end():
                return self._log(k)
            self._publish(k)

    def _bare(self) -> None:
        """A bare lockstep ring (for benchmarks): each robot forwards one number, the mean of
        its neighbours', and runs no program."""
        k, x = 0, float(self.id)
        steps = self.f_steps
        while k < steps:
            self.q = np.array([x, 0.0])
            self._publish(k)
            self._wait_for(lambda: self._both(k), lambda: self._missing(k), k)
            x = 0.5 * (self.pred.msgs[k].q[0] + self.succ.msgs[k].q[0])
            self.pred.prune(k)
            self.succ.prune(k)
            k = self.k = k + 1
            self._started(k)

    # --- start and end
    def _startup(self) -> None:
        """Wait, at most the start-up timeout, for both neighbours' tokens; after a second,
        say on stderr whom it waits for."""
        need = {nb.id for nb in (self.pred, self.succ) if nb.id >= 0}
        t0 = time.monotonic()
        limit, warned = self.cfg.startup_s, False
        while not need <= self._seen:
            waited = time.monotonic() - t0
            missing = " and ".join(f"robot {r}" for r in sorted(need - self._seen))
            if waited > limit:
                raise _Abort(f"robot {self.id}: {missing} of swarm '{self.cfg.swarm}' did not "
                             f"appear within {limit:g} s; giving up")
            if waited > 1.0 and not warned:
                warned = True
                print(f"robot {self.id}: waiting for {missing} of swarm '{self.cfg.swarm}' to "
                      f"appear (up to {limit:g} s)", file=sys.stderr, flush=True)
            self._pump(0.05)

    def _control_now(self) -> None:
        """Ask the launcher what it has announced so far (a joiner starts late)."""
        for r in self.session.get(self.keys.control, timeout=2.0,
                                  consolidation=self.zenoh.ConsolidationMode.NONE):
            if r.ok is not None:
                self._take_control(r.ok.payload.to_bytes())

    def _join(self) -> None:
        """Join behind robot ``join_after`` at instant ``join_at``: wait for its message of
        that instant and its successor's (both hold there for this robot in lockstep), start
        at the midpoint of their positions, and ask both to take this robot from then on."""
        a, J = self.pred, self.cfg.join_at
        if self.cfg.rate_hz:  # on the wall clock nobody holds: join a little ahead instead
            return self._join_on_the_clock()

        def msg_at(nb, what):
            t0 = heard = time.monotonic()
            last, asked = None, t0
            while J not in nb.msgs:
                now = time.monotonic()
                if nb.last is not None and (last is None or nb.last.step > last):
                    last, heard = nb.last.step, now
                if nb.last is not None and nb.last.step > J:
                    raise _Abort(f"robot {self.id}: {what} is past the join instant {J} "
                                 f"(at {nb.last.step})")
                limit = self.cfg.startup_s if last is None else self.cfg.wait_timeout
                if now - heard > limit or self.launcher_gone:
                    raise _Abort(f"robot {self.id}: {what} never reached the join instant {J}")
                if now - asked > 0.5:
                    asked = now
                    self._fetch(nb)
                    if self.K is None:
                        self._control_now()
                self._pump(0.05)
            return nb.msgs[J]

        ma = msg_at(a, f"robot {a.id}")
        if self.K is None:
            self._control_now()
        if self.K is None or J <= self.K:  # robots wait for the switch's word before it
            self._report("early", J)
            raise _Abort(f"robot {self.id}: a join at instant {J} is not after the phase "
                         "switch")
        self._take_successor(ma.succ)
        ms = msg_at(self.succ, f"robot {ma.succ}")
        self._ask_to_join(J, 0.5 * (np.asarray(ma.q) + np.asarray(ms.q)))

    def _join_on_the_clock(self) -> None:
        """``_join`` for a robot on the wall clock: once robot ``join_after`` is close to the
        join instant, ask it and its successor to take this robot from an instant a little
        ahead of where they are."""
        a, J = self.pred, self.cfg.join_at
        t_end = time.monotonic() + self.cfg.startup_s + self.cfg.wait_timeout
        while self.K is None or a.last is None or a.last.step < J - 8:
            if time.monotonic() > t_end or self.launcher_gone:
                raise _Abort(f"robot {self.id}: robot {a.id} never reached the join instant")
            if self.K is None:
                self._control_now()
            self._pump(0.05)
        last = a.last
        self._take_successor(last.succ)
        s_last = self.succ.last
        self._ask_to_join(max(J, last.step + 4),
                          0.5 * (np.asarray(last.q) + np.asarray(s_last.q if s_last else last.q)))

    def _take_successor(self, rid: int) -> None:
        """The joiner's successor-to-be: watch it and fetch its recent messages."""
        self.succ = _Neighbour(rid)
        self._watch(self.succ)
        self._fetch(self.succ)

    def _ask_to_join(self, k0: int, q) -> None:
        """Start at ``q`` and ask both new neighbours to take this robot from instant ``k0``
        (the successor first: in lockstep both hold that instant for it)."""
        self.q = np.asarray(q, dtype=float)
        for rid, side in ((self.succ.id, "pred"), (self.pred.id, "succ")):
            msg = wire.Join(swarm=self.keys.swarm, sender=self.id, step=k0, side=side,
                            q=(float(self.q[0]), float(self.q[1])))
            self.session.put(self.keys.join(rid), wire.encode(msg, self.cfg.key),
                             congestion_control=self.zenoh.CongestionControl.BLOCK)
        self.k = k0
        self._joining = False
        self._event(what="joined", instant=k0, after=self.pred.id, before=self.succ.id,
                    q=self.q.tolist())

    def _linger(self, most: float = 1.0) -> None:
        """At the end, stay (answering for recent messages) until both neighbours have ended
        too, or ``most`` seconds: a message still on its way is not cut off."""
        self._seen.clear()
        gone: set = set()
        t_end = time.monotonic() + most
        while time.monotonic() < t_end and not {self.pred.id, self.succ.id} <= gone:
            for kind, rid, _ in self.box.take(0.05):
                if kind == "gone":
                    gone.add(rid)

    def _summary(self, status: int, why: str | None) -> dict:
        return {"robot": self.id, "status": status, "why": why, "instant": self.k,
                "K": self.K, "sent": self.counts["sent"], "received": self.counts["received"],
                "dropped": self.counts["dropped"], "asked": self.counts.get("asked", 0),
                "latency_mean_s": self.lat / self.lat_n if self.lat_n else None,
                "latency_max_s": self.lat_max if self.lat_n else None,
                "late": self.late,
                "cpu_per_instant_us": (1e6 * (self._cpu_end - self._cpu_start)
                                       / max(1, self.k - self._k_start)
                                       if getattr(self, "_cpu_end", None)
                                       and getattr(self, "_cpu_start", None) is not None
                                       else None),
                "loop_start": self._t_start,
                "loop_start_instant": self._k_start,
                "loop_end": getattr(self, "_t_end", None) or time.time(),
                "pid": os.getpid()}

    def run(self) -> int:
        """Run the robot to the end; its exit status (0, 3 when it gave up, 130 on SIGINT)."""
        status, why = 0, None
        self._t_start, self._k_start = None, 0
        # SIGTERM ends the robot as Ctrl-C does (after a numba compile under way)
        old = signal.signal(signal.SIGTERM, raise_interrupt)
        try:
            if self.cfg.log_dir is not None:
                path = Path(self.cfg.log_dir) / f"robot-{self.id}.log"
                self.log_fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._open()
            if self.cfg.join_after is not None:
                self._join()
            self._startup()
            # everything loaded so far (NumPy, numba, Zenoh) lives to the end: keep the
            # collector off it, or a full collection stalls a robot for tens of milliseconds
            gc.collect()
            gc.freeze()
            if self.cfg.bare:
                self._bare()
            elif self.cfg.rate_hz:
                self._rate()
            else:
                self._lockstep()
            self._t_end = time.time()
            self._cpu_end = time.process_time()
            self._report("done", self.k)
            self._linger()
        except _Abort as e:
            status, why = 3, str(e)
            print(why, file=sys.stderr, flush=True)
        except KeyboardInterrupt:
            status, why = 130, "interrupted"
        finally:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the end is under way
            self._close(status, why)
            signal.signal(signal.SIGTERM, old)
        return status

    def _close(self, status: int, why) -> None:
        """Write the end summary and close everything, whatever fails on the way."""
        self._closing.set()
        try:
            self._write_json("json", self._summary(status, why))
        except Exception as e:  # noqa: BLE001 - the robot must still close
            print(f"robot {self.id}: could not write its summary: {e}", file=sys.stderr)
        if self.log_fd is not None:
            os.close(self.log_fd)
            self.log_fd = None
        if getattr(self, "session", None) is not None:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001 - the session may already be broken
                pass


def _copy(items: deque) -> list:
    """A copy of a deque another thread appends to."""
    while True:
        try:
            return list(items)
        except RuntimeError:  # it changed while being copied
            continue


def die_with_parent() -> None:
    """Linux: this process gets SIGTERM when the process that started it dies (so a killed
    launcher leaves no robots behind).

    Examples
    --------
    >>> die_with_parent()  # doctest: +SKIP
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the launcher's token still ends us
        return
    want = os.environ.get("POLYFORM_LAUNCHER_PID")
    if want and os.getppid() != int(want):
        os.kill(os.getpid(), signal.SIGTERM)


def read_log(path) -> np.ndarray:
    """A robot's log as an array ``(instants, len(LOG_COLUMNS))`` (a row cut short by a kill
    is left out).

    Examples
    --------
    >>> import tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "robot-0.log")
    >>> _ = open(path, "wb").write(np.arange(2 * len(LOG_COLUMNS) + 3, dtype=float).tobytes())
    >>> read_log(path).shape
    (2, 15)
    """
    raw = Path(path).read_bytes()
    width = 8 * len(LOG_COLUMNS)
    raw = raw[: len(raw) - len(raw) % width]
    return np.frombuffer(raw, dtype=float).reshape(-1, len(LOG_COLUMNS))


class _Abort(Exception):
    """The robot cannot go on (the message says why)."""
