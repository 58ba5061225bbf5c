"""Real Crazyflies through Bitcraze's cflib (the ``crazyflie`` extra), or the same packets
recorded without a radio (``dry_run``).

Every setpoint goes to every drone as a cflib full-state setpoint
(``Commander.send_full_state_setpoint``: position on the reference path, velocity fed forward,
level attitude), streamed at the setpoint rate and paced to the wall clock, so the drone's
onboard position controller tracks the robot program's velocity between instants (the
Crazyflie's commander stops a drone that hears no setpoint for 0.5 s, so one setpoint per
instant of 1 s would not do).

A real flight: links to every URI through cflib's ``Swarm`` with a ``CachedCfFactory``; before
takeoff each drone's battery (``pm.vbat``) and position estimate (cflib's estimator reset, then
``stateEstimate``) are checked, and a drone that is not where the scenario starts it is refused;
during the flight ``stateEstimate.x/y/z`` is logged from every drone at 50 Hz and is what the
robots sense. A lost link, an error or Ctrl-C lands every drone (straight down from its
setpoint), then stops its setpoints.

A dry run builds the same cflib ``Crazyflie`` objects with a link that records every packet
instead of sending it; the drones' positions are the prediction's.

Examples
--------
>>> check_uris(["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"], 2)
>>> check_uris(["radio://0/80/2M/E7E7E7E701"], 2)
Traceback (most recent call last):
...
polyformation.errors.InputError: 2 drones but 1 URI: give one URI per drone (--uris or [flight] uris)
"""

from __future__ import annotations

import itertools
import re
import struct
import threading
import time

import numpy as np

from ..errors import InputError
from ..interrupts import uninterrupted
from .body import Body, BodyError

__all__ = ["CflibBody", "check_uris", "decode_setpoint", "require_cflib", "RecordingLink"]

_RADIO = re.compile(r"^radio://(\d{1,3}|\*|[0-9A-Fa-f]{10})/(\d{1,3})/(250K|1M|2M)"
                    r"(/[0-9A-Fa-f]{1,10})?(\?.*)?$")
_OTHER = re.compile(r"^(usb://\d{1,3}|udp://[0-9A-Za-z.\-]+(:\d{1,5})?"
                    r"|tcp://[0-9A-Za-z.\-]+:\d{1,5})$")

#: cflib's full-state setpoint layout (``Commander.send_full_state_setpoint``).
_FULL_STATE = struct.Struct("<BhhhhhhhhhIhhh")


def check_uris(uris, drones: int) -> None:
    """One well-formed, distinct Crazyflie URI per drone, or one line saying what is wrong.

    Examples
    --------
    >>> check_uris(["usb://0", "radio://0/80/2M/E7E7E7E7E7"], 2)  # fine: nothing happens
    >>> check_uris(["usb://0", "usb://0"], 2)
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: URI 1 'usb://0' is also drone 0's
    """
    if not uris:
        raise InputError("--body cflib needs one URI per drone (--uris or [flight] uris)")
    uris = list(uris)
    if len(uris) != drones:
        raise InputError(f"{drones} drones but {len(uris)} URI{'s' if len(uris) != 1 else ''}: "
                         "give one URI per drone (--uris or [flight] uris)")
    for i, u in enumerate(uris):
        m = _RADIO.match(u)
        if m is None and not _OTHER.match(u):
            raise InputError(f"URI {i} '{u}' is not a Crazyflie URI (for example "
                             "radio://0/80/2M/E7E7E7E7E7 or usb://0)")
        if m is not None and int(m.group(2)) > 125:
            raise InputError(f"URI {i} '{u}': radio channel {m.group(2)} is not in 0..125")
    seen = {}
    for i, u in enumerate(uris):
        if u in seen:
            raise InputError(f"URI {i} '{u}' is also drone {seen[u]}'s")
        seen[u] = i


def require_cflib():
    """Import cflib, or one line saying how to install it.

    Examples
    --------
    >>> require_cflib().__name__
    'Crazyflie'
    """
    try:
        import cflib.crtp  # noqa: F401
        from cflib.crazyflie import Crazyflie
    except ImportError as e:
        raise InputError("--body cflib needs the crazyflie extra: "
                         f"pip install 'polyformation[crazyflie]' ({e})") from None
    return Crazyflie


def decode_setpoint(data: bytes) -> dict:
    """A full-state setpoint packet's numbers back in SI units (cflib sends mm and mm/s as
    16-bit integers, so each is the value truncated to 1 mm).

    Examples
    --------
    >>> d = _FULL_STATE.pack(6, 1000, -250, 1000, 300, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    >>> decode_setpoint(d)["pos"], decode_setpoint(d)["vel"]
    ([1.0, -0.25, 1.0], [0.3, 0.0, 0.0])
    """
    f = _FULL_STATE.unpack(bytes(data))
    return {"type": f[0], "pos": [f[1] / 1000, f[2] / 1000, f[3] / 1000],
            "vel": [f[4] / 1000, f[5] / 1000, f[6] / 1000],
            "acc": [f[7] / 1000, f[8] / 1000, f[9] / 1000], "quat": f[10]}


class RecordingLink:
    """A cflib link that sends nothing: it keeps every packet cflib hands it, with the flight
    time it was meant for."""

    needs_resending = False

    def __init__(self, uri: str, order=None) -> None:
        self.uri = uri
        self.clock = 0.0
        self.order = order if order is not None else itertools.count()
        self.packets: list[tuple[float, int, int, bytes, int]] = []

    def send_packet(self, pk) -> None:
        self.packets.append((self.clock, int(pk.port), int(pk.channel), bytes(pk.data),
                             next(self.order)))

    def receive_packet(self, wait=0):  # pragma: no cover - never started
        return None

    def close(self) -> None:
        pass


class CflibBody(Body):
    """Crazyflies at ``uris``, one per robot in ring order."""

    name = "cflib"

    def __init__(self, uris, setpoint_hz: float = 50.0, *, dry_run: bool = False,
                 min_battery: float = 3.7, start_tolerance: float = 0.2,
                 cache: str = "./cache") -> None:
        uris = list(uris)
        super().__init__(len(uris), setpoint_hz)
        Crazyflie = require_cflib()
        self.uris, self.dry_run = uris, dry_run
        self.min_battery, self.start_tolerance, self.cache = min_battery, start_tolerance, cache
        self.links: list[RecordingLink] = []
        self.cfs = []
        self.events: list[dict] = []
        self._lost: list[str] = []
        self._told = False
        self._est = np.zeros((self.n, 3))
        self._lock = threading.Lock()
        self._swarm = None
        if dry_run:
            order = itertools.count()
            for u in uris:
                cf = Crazyflie()
                link = RecordingLink(u, order)
                cf.link = link  # cflib's own Commander packs the packets; the link keeps them
                cf.link_uri = u
                self.cfs.append(cf)
                self.links.append(link)

    # the ground: connect, check, place

    def _place(self, ground):
        if self.dry_run:
            return ground
        self._connect(ground)
        self._t_wall = time.monotonic()
        return self._estimate()

    def _connect(self, ground) -> None:
        import cflib.crtp
        from cflib.crazyflie.swarm import CachedCfFactory, Swarm

        self._keep_cflib_log()
        cflib.crtp.init_drivers()
        if any(u.startswith("radio://") for u in self.uris):
            from cflib.drivers.crazyradio import get_serials

            try:
                found = len(get_serials())
            except Exception:  # pragma: no cover - USB access refused
                found = 0
            if not found:
                raise BodyError("no Crazyradio dongle found: radio:// URIs need one plugged in "
                                "(--dry-run flies without)")
        swarm = Swarm(self.uris, factory=CachedCfFactory(rw_cache=self.cache))  # pragma: no cover
        try:  # pragma: no cover - needs radios and drones
            swarm.open_links()
        except Exception as e:  # pragma: no cover
            last = self.events[-1]["message"] if self.events else str(e)
            raise BodyError(f"cannot link to every Crazyflie: {last}") from None
        self._swarm = swarm
        for u, scf in swarm._cfs.items():
            scf.cf.connection_lost.add_callback(lambda uri, msg: self._lost.append(uri))
            scf.cf.disconnected.add_callback(lambda uri: self._lost.append(uri))
        self._check_battery(swarm)
        swarm.reset_estimators()
        pos = swarm.get_estimated_positions()
        for i, u in enumerate(self.uris):
            p = np.array([pos[u].x, pos[u].y])
            off = float(np.linalg.norm(p - ground[i, :2]))
            if off > self.start_tolerance:
                raise BodyError(f"drone {i} ({u}) is at ({p[0]:.2f}, {p[1]:.2f}), {off:.2f} m "
                                f"from its start ({ground[i, 0]:.2f}, {ground[i, 1]:.2f}); "
                                "move it or change the scenario's initial positions")
        self._stream_estimates(swarm)  # pragma: no cover
        self.cfs = [swarm._cfs[u].cf for u in self.uris]  # pragma: no cover

    def _keep_cflib_log(self) -> None:
        """cflib logs link errors with their tracebacks; keep them in the flight's events
        instead of on the terminal."""
        import logging

        body = self

        class _Keep(logging.Handler):
            def emit(self, record):
                body.events.append({"what": "cflib", "level": record.levelname,
                                    "message": record.getMessage().strip()})

        log = logging.getLogger("cflib")
        log.handlers = [_Keep()]
        log.propagate = False

    def _check_battery(self, swarm) -> None:  # pragma: no cover - needs drones
        from cflib.crazyflie.log import LogConfig
        from cflib.crazyflie.syncLogger import SyncLogger

        for i, u in enumerate(self.uris):
            conf = LogConfig(name="battery", period_in_ms=100)
            conf.add_variable("pm.vbat", "float")
            with SyncLogger(swarm._cfs[u], conf) as logger:
                for entry in logger:
                    v = float(entry[1]["pm.vbat"])
                    break
            self.events.append({"what": "battery", "drone": i, "volts": v})
            if v < self.min_battery:
                raise BodyError(f"drone {i} ({u}) battery at {v:.2f} V, below "
                                f"{self.min_battery:.2f} V")

    def _stream_estimates(self, swarm) -> None:  # pragma: no cover - needs drones
        from cflib.crazyflie.log import LogConfig

        for i, u in enumerate(self.uris):
            conf = LogConfig(name="position", period_in_ms=20)
            for a in "xyz":
                conf.add_variable(f"stateEstimate.{a}", "float")

            def on_data(ts, data, conf, i=i):
                with self._lock:
                    self._est[i] = (data["stateEstimate.x"], data["stateEstimate.y"],
                                    data["stateEstimate.z"])

            swarm._cfs[u].cf.log.add_config(conf)
            conf.data_received_cb.add_callback(on_data)
            conf.start()

    def _estimate(self) -> np.ndarray:
        with self._lock:
            return self._est.copy()

    # in the air

    def _setpoint(self, t, pos, vel, phase):
        if self._lost and not self._told:
            self._told = True  # once: the landing that follows goes on for the others
            raise BodyError(f"lost the link to {self._lost[0]}; every other drone landed")
        if not self.dry_run:  # pragma: no cover - paced to the wall clock
            delay = self._t_wall + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        for link in self.links:
            link.clock = t
        quat = (0.0, 0.0, 0.0, 1.0)
        with uninterrupted():  # cflib's send_packet holds a lock an interrupt would keep
            for i, cf in enumerate(self.cfs):
                if self.uris[i] in self._lost:
                    continue
                cf.commander.send_full_state_setpoint(pos[i], vel[i], (0.0, 0.0, 0.0), quat,
                                                      0.0, 0.0, 0.0)
        return pos if self.dry_run else self._estimate()

    def stop(self) -> None:
        for link in self.links:
            link.clock = self.t
        with uninterrupted():
            for cf in self.cfs:
                try:
                    cf.commander.send_stop_setpoint()
                    cf.commander.send_notify_setpoint_stop()
                except Exception:  # pragma: no cover - a link already gone
                    pass

    def close(self) -> None:
        if self._swarm is not None:  # pragma: no cover - needs drones
            try:
                self._swarm.close_links()
            finally:
                self._swarm = None

    def stream(self) -> list[dict]:
        """Every packet sent, in the order sent: ``t``, ``drone``, ``uri``, ``port``, ``channel``,
        ``data`` (hex) and, for a setpoint, its numbers."""
        rows = []
        for i, link in enumerate(self.links):
            for t, port, ch, data, seq in link.packets:
                row = {"t": t, "drone": i, "uri": link.uri, "port": port, "channel": ch,
                       "data": data.hex(), "seq": seq}
                if len(data) == _FULL_STATE.size:
                    row.update(decode_setpoint(data))
                    row["kind"] = "full_state"
                elif ch == 0 and data == b"\x00":
                    row["kind"] = "stop"
                elif ch == 1 and data[:1] == b"\x00":
                    row["kind"] = "notify_stop"
                else:
                    row["kind"] = "other"
                rows.append(row)
        rows.sort(key=lambda r: r["seq"])
        return rows

    def describe(self) -> dict:
        return {"packets": sum(len(link.packets) for link in self.links),
                "body_events": self.events}
