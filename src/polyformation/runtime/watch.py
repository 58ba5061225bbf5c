"""A swarm watched from its bus: every robot's instant messages (its position, its phase, its
neighbours and its role) and the vertex robots' reports, as the frames a live view serves
and a recording keeps (``polyform swarm --live``, ``polyform robot --live/--record``).

Whoever holds a session on the swarm's bus can watch it: the ground station, or any robot
process. Nothing is sent; the robots' protocol is unchanged. A frame is the instant the ring
has reached: for each robot its message of that instant, or its latest one before it (a
robot that fell silent stays where it was last seen); the ring's order is walked from the
anchor along the successors that the robots name, and kept as it was while a repair is
under way. The times are the run's: the estimation's instants at its ``dt``, the
formation's from the phase switch at the formation's ``dt`` (a swarm with faults, as a
mission: every instant at the formation's ``dt``, as its result has them).

Examples
--------
>>> from polyformation.io.scenario import load_scenario
>>> from polyformation.runtime import wire
>>> from polyformation.runtime.loopback import LoopbackHub
>>> from polyformation.runtime.transport import Keys
>>> hub, keys = LoopbackHub(), Keys("demo")
>>> bus = hub.transport()
>>> w = BusWatch(bus, keys, load_scenario("triangle-7"))
>>> for r in range(7):
...     bus.put(keys.robot(r), wire.encode(wire.Instant(
...         swarm="demo", sender=r, step=0, q=(float(r), 0.0), succ=(r + 1) % 7,
...         vertex=r in (0, 2, 5), anchor=r == 0), None))
>>> f = w.frame()
>>> f["step"], f["topology"]["vertices"], f["q"][3].tolist()
(0, [0, 2, 5], [3.0, 0.0])
"""

from __future__ import annotations

import threading

import numpy as np

from . import wire
from .swarm_result import _ring_order
from .transport import Keys

__all__ = ["BusWatch", "Watching"]

#: A robot whose latest message is this many instants behind the newest is not taken as
#: being in the ring (a robot that was killed, frozen or dropped).
STALE = 16


class BusWatch:
    """The instant messages and reports of swarm ``keys`` on ``bus`` (HMAC ``key``) for
    ``scenario``; ``frame()`` is the latest instant reached, ``frames()`` every one seen so
    far (``keep``), ``events()`` the counts and faults reported."""

    def __init__(self, bus, keys: Keys, scenario, key: bytes | None = None,
                 keep: bool = True, mission: bool = False) -> None:
        ring = scenario.ring()
        self.keys, self.key, self.keep = keys, key, keep
        self.ring = ring
        self.e_dt, self.f_dt = float(scenario.estimation.dt), float(scenario.formation.dt)
        if mission:
            self.e_dt = self.f_dt
        self.r_star = np.asarray(scenario.desired_r_star(), dtype=float).tolist()
        self.first = {"order": list(range(ring.n)), "vertices": list(ring.vertices),
                      "r_star": self.r_star}
        self.topology = self.first
        self.lock = threading.Lock()
        self.at: dict[int, dict] = {}  # instant -> robot -> (x, y, phase, succ, vertex, anchor)
        self.held: dict[int, tuple] = {}  # robot -> (instant, its row): the latest shown
        self.newest, self.K, self.shown = -1, None, -1
        self._events: list[dict] = []
        self.reported: list[dict] = []  # (every one, for a recording)
        self.gone: set = set()
        self.size = ring.n
        self.switch = None  # the phase switch, as the ground station announced it
        self.subs = [bus.subscribe(keys.robot("*"), self._instant),
                     bus.subscribe(keys.report, self._report),
                     bus.subscribe(keys.control, self._control)]

    def _control(self, payload: bytes) -> None:
        msg = wire.decode(payload, self.key)
        if isinstance(msg, wire.Control) and msg.kind == "switch" and \
                wire.check(msg, self.keys.swarm, None) is None:
            with self.lock:
                self.switch = self.K = int(msg.step)

    def _instant(self, payload: bytes) -> None:
        msg = wire.decode(payload, self.key)
        if not isinstance(msg, wire.Instant) or \
                wire.check(msg, self.keys.swarm, None) is not None or msg.sender < 0:
            return
        row = (msg.q[0], msg.q[1], msg.phase, msg.succ, msg.vertex, msg.anchor)
        with self.lock:
            self.at.setdefault(msg.step, {})[msg.sender] = row
            self.newest = max(self.newest, msg.step)
            self.size = max(self.size, msg.sender + 1)
            if msg.phase == 1 and self.switch is None and (self.K is None or
                                                           msg.step - 1 < self.K):
                self.K = msg.step - 1  # (the switch's instant is sent in the estimation)

    def _report(self, payload: bytes) -> None:
        msg = wire.decode(payload, self.key)
        if not isinstance(msg, wire.Report) or wire.check(msg, self.keys.swarm, None):
            return
        if msg.kind == "final" and msg.sender in self.ring.vertices:
            v = list(self.ring.vertices)
            j = (v.index(msg.sender) - 1) % self.ring.m  # the chain that ends there
            e = {"kind": "estimate", "t": self.time(msg.step),
                 "chain": [int(v[j]), int(msg.sender)],
                 "robots": int(self.ring.chain_sizes[j]), "estimate": int(msg.value)}
        elif msg.kind == "fault" and msg.value not in self.gone:  # (both neighbours say so)
            self.gone.add(msg.value)
            e = {"kind": "event", "t": self.time(msg.step),
                 "what": f"robot {msg.value} gone (seen by robot {msg.sender})"}
        else:
            return
        with self.lock:
            self._events.append(e)
            self.reported.append(e)

    def show(self, views, last: bool = False) -> None:
        """Hand every one of ``views`` (``viz.live.LiveView``, or what has its ``frame`` and
        ``event``) the newest frame, if new, and the events reported since the last call."""
        f, events = self.frame(last), self.events()
        for view in views:
            if f is not None:
                view.frame(f["phase"], f["k"], 0.0, f["q"], topology=f["topology"], t=f["t"])
            for e in events:
                view.event(e)

    def time(self, step: int) -> float:
        """The run's time [s] of instant ``step`` (counted from the start)."""
        if self.K is None or step <= self.K:
            return step * self.e_dt
        return self.K * self.e_dt + (step - self.K) * self.f_dt

    def events(self) -> list[dict]:
        """The counts and faults reported so far, in time order (and forgotten)."""
        with self.lock:
            out, self._events = self._events, []
        return sorted(out, key=lambda e: e["t"])

    def frame(self, last: bool = False) -> dict | None:
        """The newest instant that every robot in the ring may have reached (one before the
        newest message; ``last``: the newest, once the robots have ended), if it is new since
        the last call: ``step``, ``t``, ``phase``, ``k`` (the instant in its phase), ``q``
        ``(robots, 2)`` (each robot at its message of that instant or its latest before;
        NaN: never seen) and ``topology``; else ``None``."""
        with self.lock:
            step = self.newest - 1 if self.newest > 0 and not last else self.newest
            if step < 0 or step <= self.shown:
                return None
            fresh = [(k, dict(self.at[k])) for k in range(step - STALE, step + 1)
                     if k in self.at]
            if not self.keep:  # (what no frame needs any more)
                for k in [k for k in self.at if k < step - STALE]:
                    del self.at[k]
        self.shown = step
        for k, rows in fresh:
            for r, row in rows.items():
                self.held[r] = (k, row)
        f, self.topology = self._frame(step, {r: row for r, (k, row) in self.held.items()
                                              if k >= step - STALE}, self.held, self.topology)
        return f

    def frames(self) -> list[dict]:
        """Every instant seen, in order, each robot at its message of that instant or its
        latest before (``keep``)."""
        with self.lock:
            at = {k: dict(v) for k, v in self.at.items()}
        out, held, topo = [], {}, self.first
        for step in sorted(at):
            for r, row in at[step].items():
                held[r] = (step, row)
            fresh = {r: row for r, (s, row) in held.items() if s >= step - STALE}
            f, topo = self._frame(step, fresh, held, topo)
            out.append(f)
        return out

    def _frame(self, step: int, fresh: dict, held: dict, topology: dict):
        """The frame of instant ``step`` and the ring's topology then (``topology``: what it
        was before, kept while the successors do not close a ring)."""
        q = np.full((self.size, 2), np.nan)
        for r, (_, row) in held.items():
            if r < self.size:
                q[r] = row[0], row[1]
        anchors = sorted((r for r, row in fresh.items() if row[5]),
                         key=lambda r: -held[r][0])
        if anchors:
            got = _ring_order(anchors[0], {r: int(row[3]) for r, row in fresh.items()},
                              {r: bool(row[4]) for r, row in fresh.items()})
            if got is not None and len(got[1]) == self.ring.m:
                topology = {"order": [int(r) for r in got[0]],
                            "vertices": [int(v) for v in got[1]], "r_star": self.r_star}
        phase = 1 if self.K is not None and step >= self.K else 0
        return ({"step": step, "t": self.time(step), "q": q, "topology": topology,
                 "phase": "formation" if phase else "estimation",
                 "k": step - self.K if phase else step}, topology)


class Watching:
    """A robot process watching its swarm on its own session (``polyform robot --live``,
    ``--record``, ``--ros2``): ``start(bus)`` once the robot's transport is open
    (``RobotNode.on_open``), then a thread hands every one of ``views`` (a live view, a ROS 2
    bridge: ``make(bus)`` for one that needs the session) the newest frame ``rate`` times a
    second; ``stop()`` sends the last and writes the recording ``record`` (every instant
    heard) if asked."""

    def __init__(self, scenario, swarm: str, key: bytes | None = None, views=(),
                 record=None, rate: float = 30.0, make=None) -> None:
        self.sc, self.keys, self.key = scenario, Keys(swarm), key
        self.views, self.record, self.gap = [v for v in views if v], record, 1.0 / rate
        self.make = make
        self.watch, self.thread, self.closed = None, None, False
        self.done = threading.Event()

    def start(self, bus) -> None:
        if self.make is not None:
            self.views.append(self.make(bus))
        self.watch = BusWatch(bus, self.keys, self.sc, self.key, keep=self.record is not None)
        if self.views:
            self.thread = threading.Thread(target=self._serve, daemon=True)
            self.thread.start()

    def _serve(self) -> None:
        while not self.done.wait(self.gap):
            self.watch.show(self.views)

    def stop(self):
        """End the watch: the last frame and the counts to the views, the recording written
        (its path, or None)."""
        self.done.set()
        if self.thread is not None:
            self.thread.join(5.0)
        if self.watch is None:  # (the robot ended before its session opened)
            return None
        self.watch.show(self.views, last=True)
        for view in self.views:
            view.finish()
        if self.record is None:
            return None
        from ..viz.record import write_frames

        return write_frames(self.watch.frames(), list(self.watch.reported), self.record)

    def close(self) -> None:
        """``stop``, then every view closed (a live view's server stopped), whatever
        ``stop`` raised; once."""
        if self.closed:
            return
        self.closed = True
        try:
            self.stop()
        finally:
            for view in self.views:
                view.close()
