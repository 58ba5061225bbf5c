"""One robot as its own process: the robot program (``robot.program``) over a transport
(``runtime.transport``: Zenoh; ``runtime.loopback`` for robots in threads of one process).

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

What a message means, the phases and the faults are the protocol's (``runtime.protocol``);
this module is its I/O: the transport, the clocks, waiting and the log.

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..interrupts import raise_interrupt
from . import wire
from .node_freeze import Freezing
from .node_join import Joining
from .node_log import HandOver
from .protocol import RobotProtocol, _Abort, _Neighbour, phase_params
from .transport import Mailbox, Transport, ZenohTransport

__all__ = ["NodeConfig", "RobotNode", "LOG_COLUMNS", "phase_params", "read_log", "die_with_parent"]

#: One row of a robot's log per instant: the instant, the phase (0 estimation, 1 formation),
#: position and velocity at the start of the instant, role, the last real-valued estimate and
#: measured ratio (vertex robots), its count, its chain versions and its neighbours.
LOG_COLUMNS = ("step", "phase", "qx", "qy", "vx", "vy", "vertex", "anchor", "value", "ratio",
               "count", "vu", "vd", "pred", "succ")
HISTORY = 2 * wire.STEP_WINDOW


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
    #: the silence limit [s]: the lease of this robot's session (``runtime.node_freeze``)
    silence_s: float | None = None
    #: lockstep: stop this process (``SIGSTOP``) before it sends this instant
    freeze_at: int | None = None
    #: hand the record to a ground station at the end (``runtime.node_log``)
    hand_over: bool = False

    @property
    def startup_s(self) -> float:
        return self.wait_timeout if self.startup_timeout is None else self.startup_timeout


class RobotNode(RobotProtocol, Joining, Freezing, HandOver):
    """One robot process (``run`` returns its exit status)."""

    def __init__(self, cfg: NodeConfig, transport: Transport | None = None) -> None:
        """``transport``: what the robot talks over (by default a Zenoh session on the
        configuration's endpoints, opened when the robot runs)."""
        super().__init__(cfg)
        self.bus = transport
        self.box = Mailbox()
        self.history: deque = deque(maxlen=HISTORY)
        self.events: list[dict] = []
        self.launcher_gone = False
        self.log_fd = None
        self._seen, self._pending_gone = set(), {}  # (tokens seen; gone, not yet believed)
        self._poke = b"poke:" + os.urandom(16)
        self._closing = threading.Event()
        self.late = 0
        self.killed = False
        #: called with the transport once it is open, and before it closes
        self.on_open = self.on_close = None

    # --- the transport
    def _open(self) -> None:
        cfg, keys = self.cfg, self.keys
        if self.bus is None:
            self.bus = ZenohTransport(cfg.listen, cfg.connect, cfg.zenoh_config,
                                      lease_s=cfg.silence_s)
        b = self.bus
        # a neighbour that stops reading must not stop this robot: what cannot be sent is
        # dropped (asked for again from this robot's recent history); a router's client sends
        # reliably: a router drops under load, and every drop costs a query through it
        self.pub = b.publisher(keys.robot(self.id), lossy=getattr(b, "mode", "peer") != "client")
        self.rep = b.publisher(keys.report)
        self.subs = [b.subscribe(keys.control, lambda p: self._event_in(("control", None, p))),
                     b.subscribe(keys.join(self.id), lambda p: self._event_in(("join", None, p))),
                     b.serve(keys.robot(self.id), lambda: _copy(self.history)),
                     b.watch_alive(keys.alive("launcher"), self._launcher)]
        for nb in (self.pred, self.succ):
            if nb.id >= 0:
                self._watch(nb)
        self.token = b.token(keys.alive(self.id))
        self._watchdog = threading.Thread(target=self._tick, daemon=True)
        self._watchdog.start()
        if self.on_open is not None:  # (a watcher on the same session: ``runtime.watch``)
            self.on_open(b)

    # --- waking the robot
    # A neighbour's messages come through a channel that the robot reads itself (a Python
    # callback per message costs a thread hand-over each in Zenoh); anything else (tokens,
    # the launcher, joins) comes through callbacks into the mailbox, and wakes a robot that
    # waits on a channel by a "poke": a payload put on that neighbour's key for this
    # transport only, known to this robot alone. A watchdog pokes every quarter second, so that no
    # wait outlasts its bound.
    def _event_in(self, item) -> None:
        self.box.put(item)
        self._poke_now()

    def _poke_now(self) -> None:
        for rid in (self.pred.id, self.succ.id):
            if rid >= 0:
                try:
                    self.bus.put(self.keys.robot(rid), self._poke, local=True)
                except Exception:  # noqa: BLE001 - the transport is closing
                    return

    def kill(self) -> None:
        """End this robot at its next wake-up, silently, as a ``SIGKILL`` ends a process (a
        robot on a thread of the launcher's own, ``runtime.loopback``)."""
        self.killed = True
        self._event_in(("launcher", None, None))

    def _launcher(self, up: bool) -> None:
        self._event_in(("here" if up else "gone", "launcher", time.time()))

    def _watch(self, nb: _Neighbour) -> None:
        """Subscribe to a neighbour's messages and its liveliness token."""
        rid = nb.id
        if self.cfg.rate_hz:  # a clock-driven robot never waits on a channel: callbacks
            nb.sub = self.bus.subscribe(self.keys.robot(rid),
                                        lambda p: self.box.put(("msg", rid, p)))
            nb.fifo = False
        else:
            nb.sub = self.bus.channel(self.keys.robot(rid))
            nb.fifo = True

        def alive(up: bool, rid=rid):
            self._event_in(("here" if up else "gone", rid, time.time()))

        nb.token = self.bus.watch_alive(self.keys.alive(rid), alive)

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
        for payload in self.bus.query(self.keys.robot(nb.id), 0.5):
            self._take_state(nb.id, payload, fetched=True)

    # --- messages in
    def _drain(self) -> bool:
        """Take every neighbour message waiting in the channels; whether there was one."""
        got = False
        for nb in (self.pred, self.succ):
            while nb.sub is not None and nb.fifo:
                payload = nb.sub.try_recv()
                if payload is None:
                    break
                got = True
                self._take_state(nb.id, payload)
        return got

    def _pump(self, timeout: float, wait_on: _Neighbour | None = None) -> None:
        """Handle what arrived; if nothing has, wait: on ``wait_on``'s channel (until a message
        or a poke), else up to ``timeout`` s on the mailbox (in short naps, reading the
        channels in between)."""
        got = self._events(0) | self._drain()
        if got or not timeout:
            return
        if wait_on is not None and wait_on.sub is not None and wait_on.fifo:
            self._take_state(wait_on.id, wait_on.sub.recv())
        else:
            self._events(timeout)
        self._events(0)
        self._drain()

    def _events(self, timeout: float) -> bool:
        self._check_awake()
        self._due_gone()
        items = self.box.take(timeout)
        self._check_awake()  # (a process woken after its neighbours let it go)
        for kind, rid, data in items:
            if kind == "msg":
                self._take_state(rid, data)
            elif kind == "control":
                self._take_control(data)
            elif kind == "join":
                self._take_join(data)
            elif kind == "gone":
                self._maybe_gone(rid, data)
            elif kind == "here":
                self._seen.add(rid)
                self._pending_gone.pop(rid, None)
            elif kind == "launcher":
                self.launcher_gone = True
        return bool(items)

    # --- messages out
    def _publish(self, k: int) -> None:
        payload = wire.encode(self._message(k), self.cfg.key)
        self.history.append(payload)
        self.pub(payload)
        self.counts["sent"] += 1

    def _report(self, kind: str, step: int, value: int = 0, t: float = 0.0) -> None:
        msg = wire.Report(swarm=self.keys.swarm, sender=self.id, step=int(step), kind=kind,
                          value=int(value), t=t)
        self.rep(wire.encode(msg, self.cfg.key))

    def _event(self, **entry) -> None:
        self.events.append(entry)
        self._write_json("events.jsonl", entry, append=True)

    def _write_json(self, suffix: str, obj, append: bool = False) -> None:
        if self.cfg.log_dir is None:
            return
        path = Path(self.cfg.log_dir) / f"robot-{self.id}.{suffix}"
        with open(path, "a" if append else "w") as fh:
            fh.write(json.dumps(obj) + "\n")

    def _log(self, k: int) -> None:
        if self.log_fd is None and self._rows is None:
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
        if self.log_fd is not None:
            os.write(self.log_fd, row.tobytes())
        if self._rows is not None:
            self._rows += row.tobytes()
        self._v_old = None

    # --- the ring changes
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

    # --- the loops

    def _lockstep(self) -> None:
        k = self.k
        self._fault_at(k)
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
            self._fault_at(k)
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
                self._apply_leaves(k)
                self._apply_joins(k)
            self._apply_leaves(k)  # (a robot behind the clock does not wait above)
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
        """Wait, at most the start-up timeout, for both neighbours' tokens (or until the
        launcher is gone); after a second, say on stderr whom it waits for."""
        need = {nb.id for nb in (self.pred, self.succ) if nb.id >= 0}
        t0 = time.monotonic()
        limit, warned = self.cfg.startup_s, False
        while not need <= self._seen:
            waited = time.monotonic() - t0
            missing = " and ".join(f"robot {r}" for r in sorted(need - self._seen))
            if self.launcher_gone:
                raise _Abort(f"robot {self.id}: the launcher is gone; stopping")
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
        for payload in self.bus.query(self.keys.control, 2.0):
            self._take_control(payload)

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
        # SIGTERM ends the robot as Ctrl-C does (after a numba compile under way); a robot in
        # a thread of its own (``runtime.loopback``) leaves signals to the main thread
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGTERM, raise_interrupt) if main else None
        try:
            if self.cfg.log_dir is not None:
                path = Path(self.cfg.log_dir) / f"robot-{self.id}.log"
                self.log_fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._keep_rows()
            self._open()
            if self.cfg.join_after is not None:
                self._join()
            self._startup()
            # everything loaded so far (NumPy, numba, Zenoh) lives to the end: keep the
            # collector off it, or a full collection stalls a robot for tens of milliseconds
            if main:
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
            if self.killed:
                why = "killed"
            else:
                print(why, file=sys.stderr, flush=True)
        except KeyboardInterrupt:
            status, why = 130, "interrupted"
        finally:
            if main:
                signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the end is under way
            self._close(status, why)
            if main:
                signal.signal(signal.SIGTERM, old)
        return status

    def _close(self, status: int, why) -> None:
        """Write the end summary and close everything, whatever fails on the way."""
        self._closing.set()
        summary = self._summary(status, why)
        try:
            self._write_json("json", summary)
        except Exception as e:  # noqa: BLE001 - the robot must still close
            print(f"robot {self.id}: could not write its summary: {e}", file=sys.stderr)
        if status != 130 and not self.killed:
            self._hand_over(status, summary)
        if self.log_fd is not None:
            os.close(self.log_fd)
            self.log_fd = None
        if self.on_close is not None:
            try:
                self.on_close()
            except Exception as e:  # noqa: BLE001 - the robot must still close
                print(f"robot {self.id}: its watcher failed: {e}", file=sys.stderr)
        if self.bus is not None:
            try:
                self.bus.close()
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
