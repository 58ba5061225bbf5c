"""The ground station on its own (``polyform ground``): for a swarm whose robots were started
by hand, on any hosts, each with ``polyform robot SCENARIO --swarm NAME --id I --connect
ENDPOINT``. It plays the paper's ground station (the phase switch; on the wall clock, the
time of instant 0), watches the robots' reports, and at the end gathers every robot's record
over the bus (``runtime.node_log``) into the result that ``polyform swarm`` gives: the same
``RunResult`` as ``polyform run`` in lockstep without faults, a ``MissionResult`` where
robots were lost (their rows as the ground station heard them; their neighbours' reports
say when they went).

Examples
--------
>>> res = run_ground("triangle-7", swarm="lab", connect=["tcp/10.0.0.1:7447"],
...                  key_file="swarm.key")  # doctest: +SKIP
>>> res.summary()["robots"]  # doctest: +SKIP
7
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.scenario import load_scenario
from . import wire
from .launcher import SwarmError, _check, _Launcher
from .node import LOG_COLUMNS
from .swarm_result import SwarmResult, assemble
from .swarm_setup import Fault, _transport
from .transport import TRANSPORTS, ZenohTransport, require_secured, require_zenoh

__all__ = ["run_ground"]

#: Seconds the ground station waits for a robot's record once it says it is ready.
ASK_S = 2.0


class _Ground(_Launcher):
    """A ground station with no processes of its own: the robots are out there."""

    def __init__(self, sc, *, listen, connect, **kw) -> None:
        super().__init__(sc, None, faults=[], formation_steps=None, **kw)
        self.listen, self.connect = listen, list(connect)
        self.records: dict[int, dict] = {}  # id -> {"rows", "events", "end"}
        self.ready: dict[int, int] = {}  # id -> its exit status (its record is ready)
        self.gone: dict[int, list] = {}  # id -> the fault reports that say so
        self.heard: dict[int, dict] = {}  # id -> instant -> row (from its messages)

    def start(self) -> None:
        self.bus = ZenohTransport(self.listen, self.connect, self.zenoh_config)
        self.me = None
        self.router = self.connect[0] if self.bus.mode == "client" else None
        self._station()
        self.heard_sub = self.bus.subscribe(self.keys.robot("*"), self._heard)
        self.endpoints = [e for e in [self.listen, *self.connect] if e]

    def _heard(self, payload: bytes) -> None:
        msg = wire.decode(payload, self.key)
        if not isinstance(msg, wire.Instant) or wire.check(msg, self.keys.swarm, None) or \
                not 0 <= msg.sender < 100_000:
            return
        self.heard.setdefault(msg.sender, {})[msg.step] = (
            msg.step, msg.phase, *msg.q, *msg.v_succ, msg.vertex, msg.anchor, np.nan, np.nan,
            0, msg.ver_pred, msg.ver_succ, msg.pred, msg.succ)

    def _expected(self) -> int:
        return self.n

    def _halted(self, rid: int, k: int) -> None:
        """(A robot told to halt by hand: its neighbours report it when it goes.)"""

    def _froze(self, rid: int, k: int, t: float) -> None:
        """(A robot that froze: its neighbours report it when its silence is past the
        limit.)"""

    def _other(self, msg) -> None:
        if msg.kind == "record":
            self.ready[msg.sender] = msg.value
        elif msg.kind == "fault":
            self.gone.setdefault(msg.value, []).append(msg.sender)

    def _gather_ready(self) -> None:
        for rid in [r for r in self.ready if r not in self.records]:
            for payload in self.bus.query(self.keys.log(rid), ASK_S):
                msg = wire.decode(payload, self.key)
                if isinstance(msg, wire.Log) and msg.sender == rid and \
                        wire.check(msg, self.keys.swarm, None) is None:
                    rows = np.frombuffer(msg.rows, dtype=float).reshape(-1, len(LOG_COLUMNS))
                    self.records[rid] = {"rows": rows, "events": json.loads(msg.events),
                                         "end": json.loads(msg.end)}
                    # (reliably: the robot stays until it hears this, at most its wait)
                    self.bus.put(self.keys.control, wire.encode(wire.Control(
                        swarm=self.keys.swarm, kind="collected", step=rid), self.key))

    def wait(self) -> None:
        """Until every robot of the ring (and every one heard) has handed its record over
        or was reported gone by a neighbour."""
        self._watching: dict = {}
        anchor, shown = self.ring.anchor, 0
        if self.progress is not None:
            self._watching[anchor] = [self._watch(anchor), -1]
        t_end = time.monotonic() + self.timeout
        while True:
            self._start_clock()
            self._reports(0.02)
            self._show()
            self._gather_ready()
            if self.progress is not None and self._watching[anchor][1] > shown:
                self.progress(self._watching[anchor][1] - shown)
                shown = self._watching[anchor][1]
            failed = {r: g for r, g in self.records.items()
                      if g["end"]["status"] != 0 and r not in self.gone}
            if failed:
                r = min(failed)
                raise SwarmError(f"robot {r} failed: {failed[r]['end'].get('why')}")
            ids = set(range(self.n)) | set(self.heard)
            if self.K is not None and all(r in self.records or r in self.gone for r in ids):
                self._show(last=True)
                return
            if time.monotonic() > t_end:
                missing = sorted(r for r in ids if r not in self.records and r not in self.gone)
                raise SwarmError(f"the swarm did not finish within {self.timeout:.0f} s "
                                 f"(no record from robots {missing})")

    def stop(self) -> None:
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None
        if self.bus is not None:
            try:
                self.bus.close()
            except Exception:  # noqa: BLE001 - already closed
                pass
            self.bus = None

    def logs(self) -> dict:
        """Every robot's record; a robot lost on the way: its rows as heard."""
        out = dict(self.records)
        for rid in self.gone:
            if rid not in out:
                heard = self.heard.get(rid, {})
                rows = np.array([heard[k] for k in sorted(heard)], dtype=float).reshape(
                    -1, len(LOG_COLUMNS))
                out[rid] = {"rows": rows, "events": [], "end": None}
        return out

    def lost(self) -> None:
        """The robots lost, as the faults of a mission (when their neighbours said so)."""
        for rid, by in sorted(self.gone.items()):
            seen = [r for r in self.reports if r["kind"] == "fault" and r["value"] == rid]
            rows = self.logs()[rid]["rows"]
            last = int(rows[-1, 0]) + 1 if len(rows) else min(r["instant"] for r in seen)
            self.faults.append(Fault("gone", rid, last))
            self.killed[rid] = {"t": min(r["t"] for r in seen), "seen_instant": last}


def run_ground(scenario, *, swarm: str, connect=(), listen: str | None = None,
               key_file=None, zenoh_config=None, rate: float | None = None,
               timeout: float = 600.0, wait_timeout: float = 10.0, force: bool = False,
               progress=None, ros2=None) -> SwarmResult:
    """Be the ground station of swarm ``swarm`` (robots started elsewhere, all on
    ``scenario``), connected to ``connect`` (a client of that router; with ``listen``, a
    peer), until every robot has handed its record over or was lost; the result, as
    ``run_swarm`` gives it.

    Raises
    ------
    InputError : the scenario or an option cannot run (one line).
    SwarmError : a robot failed, or the swarm did not finish within ``timeout``.

    Examples
    --------
    >>> run_ground("triangle-7", swarm="lab", connect=["tcp/127.0.0.1:7447"])  # doctest: +SKIP
    """
    sc = load_scenario(scenario)
    ring, r_star, checks = _check(sc, [], force)
    kind = TRANSPORTS.get("zenoh")
    require_zenoh()
    if rate is not None and not rate > 0:
        raise InputError(f"--rate must be > 0, got {rate}")
    require_secured([listen, *connect], key_file, zenoh_config)
    log_dir = Path(tempfile.mkdtemp(prefix="polyform-ground-"))
    G = _Ground(sc, listen=listen, connect=connect, rate=rate, key_file=key_file,
                zenoh_config=zenoh_config, timeout=timeout, wait_timeout=wait_timeout,
                name=swarm, log_dir=log_dir, progress=progress, transport=kind, ros2=ros2)
    t0 = time.time()
    try:
        G.start()
        G.wait()
    finally:
        G.stop()
        shutil.rmtree(log_dir, ignore_errors=True)
    logs = G.logs()
    G.lost()
    if G.K is None:
        raise SwarmError("the robots ended before the phase switch")
    ends = [g["end"] for g in logs.values() if g["end"]]
    return assemble(sc, ring, r_star, checks, logs, G,
                    _transport(kind, rate, zenoh_config, key_file, G.router),
                    [e["pid"] for e in ends], 0, t0)
