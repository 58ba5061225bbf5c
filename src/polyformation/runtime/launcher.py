"""A swarm of robot processes: one OS process per robot (``polyform robot``), over Zenoh on
loopback, launched, watched, faulted and gathered into the same result as ``polyform run``.

The launcher is also the paper's ground station: it announces the instant of the phase switch
(``runtime.node``). It kills robots (``SIGKILL``) and starts joiners when told, and after the run
reads every robot's log into a ``RunResult`` (no fault: the same object, files and summary as
``polyform run``) or a ``MissionResult`` (kills and joins: frames from the switch on, events
with the instants their neighbours detected them and the formation was back within tolerance).
It never lets a robot outlive it: robots end with the run, on Ctrl-C, on a failure, and when
the launcher itself dies (their parent-death signal, and its liveliness token).

Examples
--------
>>> res = run_swarm("triangle-7")  # doctest: +SKIP
>>> res.summary()["processes"]     # doctest: +SKIP
7
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..errors import InputError
from ..io.scenario import Scenario, load_scenario
from ..model.analysis import require_stable
from ..model.topology import check_events
from . import wire
from .loopback import LoopbackHub, RobotThread
from .node import NodeConfig
from .swarm_result import SwarmResult, _gather, assemble
from .transport import LOOPBACK, TRANSPORTS, Keys, Mailbox, ZenohTransport, free_ports, \
    open_router
from ..sim.simulation import scenario_checks
from .swarm_setup import Fault, _check_ros2, _check_transport, _run_key, _spec, _transport, \
    equal_chains, parse_fault
from .watch import BusWatch

__all__ = ["Fault", "parse_fault", "run_swarm", "equal_chains", "SwarmResult", "SwarmError"]

#: Instants of lead the launcher gives a rate-driven swarm for the phase switch.
RATE_LEAD = 3
#: Instants ahead of the newest that a swarm told to land (ROS 2 ``land``) stops at.
STOP_LEAD = 8
#: Seconds of start-up a robot is allowed per robot process of the swarm (besides the
#: wait timeout): a first robot waits for the last to start.
STARTUP_S_PER_ROBOT = 2.0


class SwarmError(RuntimeError):
    """The swarm did not finish (a robot gave up, the run timed out)."""


def _check(sc: Scenario, faults, force: bool):
    if sc.is_mission:
        raise InputError("swarm runs a scenario without [perturbations], [[events]] or "
                         "[safety] (the network brings its own perturbations; faults come "
                         "from --kill and --join; robot processes have no safety filter yet)")
    ring, r_star = sc.ring(), sc.desired_r_star()
    checks = scenario_checks(sc)
    if not force:
        require_stable(ring, checks)
    events = [{"step": x.step, "leave": x.robot} if x.kind in ("kill", "freeze") else
              {"step": x.step, "join": {"after": x.robot, "position": [0.0, 0.0]}}
              for x in faults]
    check_events(ring, r_star, events)  # an impossible kill or join: one line, up front
    return ring, r_star, checks


class _Launcher:
    """The processes, the ground station and the bookkeeping of one swarm run."""

    def __init__(self, sc, spec, *, rate, faults, formation_steps, key_file, zenoh_config,
                 timeout, wait_timeout, name, log_dir, progress, bare=False, transport=None,
                 robot_args=None, ros2=None, router=None, hosts=None, silence=None):
        self.bare = bare
        # ``router``: None, a mesh of peers; "": a router of its own; an endpoint: that one
        self.router, self.router_session = router, None
        # ``hosts``: K simulated hosts (network namespaces), a router on each
        self.hosts, self.sim_hosts, self.routers = hosts, None, []
        self.silence, self.frozen = silence, {}  # frozen: id -> {"t", "seen_instant", ...}
        self.robot_args = robot_args or {}
        self.ros2, self.bridge, self.stopping = ros2, None, False
        self.started_at = time.monotonic()
        self.kind = transport or TRANSPORTS.get("zenoh")  # a TransportKind
        self.hub = None if self.kind.processes else LoopbackHub()
        self.sc, self.spec, self.rate = sc, spec, rate
        self.faults = sorted(faults, key=lambda x: x.step)
        self.formation_steps = formation_steps
        self.key_file, self.zenoh_config = key_file, zenoh_config
        self.key = wire.read_key(key_file) if key_file is not None else None
        self.timeout, self.wait_timeout = timeout, wait_timeout
        self.keys = Keys(name)
        self.log_dir = Path(log_dir)
        self.progress = progress
        self.ring = sc.ring()
        self.n = self.ring.n
        self.box = Mailbox()
        self.procs: dict = {}  # id -> subprocess.Popen (or a loopback RobotThread)
        self.killed: dict[int, dict] = {}
        self.finals: dict[int, tuple[int, int]] = {}
        self.reports: list[dict] = []
        self.P, self.K = 0, None
        self.bus = None
        self.start_at = None
        self.joins = [x for x in self.faults if x.kind == "join"]
        self.join_ids = [self.n + j for j in range(len(self.joins))]  # the joiners' ids
        # robots start one after another (about a second each on 2 cores): the first waits
        # for the last to appear
        self.startup_timeout = self.wait_timeout + STARTUP_S_PER_ROBOT * (
            self.n + len(self.joins))

    # --- robots
    def _config(self, rid: int, endpoint, connect, join: Fault | None) -> NodeConfig:
        """What robot ``rid`` is told (a process gets it as its command line)."""
        halt, due, freeze = None, (), None
        if not self.rate:  # lockstep: every fault takes effect at exactly its instant
            halt, freeze = (next((x.step for x in self.faults if x.kind == kind and
                                  x.robot == rid), None) for kind in ("kill", "freeze"))
            due = tuple((x.step, jid) for x, jid in zip(self.joins, self.join_ids)
                        if x.robot == rid)
        return NodeConfig(
            swarm=self.keys.swarm, robot=rid, scenario=self.sc, listen=endpoint,
            connect=list(connect), key=self.key, zenoh_config=self.zenoh_config,
            log_dir=str(self.log_dir), rate_hz=self.rate, formation_steps=self.formation_steps,
            join_after=None if join is None else join.robot,
            join_at=0 if join is None else join.step, wait_timeout=self.wait_timeout,
            startup_timeout=self.startup_timeout, halt_at=halt, join_due=due, bare=self.bare,
            silence_s=self.silence, freeze_at=freeze)

    def _command(self, cfg: NodeConfig) -> list[str]:
        """``polyform robot``'s command line for ``cfg``."""
        cmd = [sys.executable, "-m", "polyformation", "robot", "--swarm", cfg.swarm,
               "--id", str(cfg.robot), str(self.spec), "--log-dir", cfg.log_dir,
               "--wait-timeout", str(cfg.wait_timeout), "--startup-timeout",
               str(cfg.startup_timeout)]
        if cfg.listen is not None:  # (none: a client of the router)
            cmd += ["--endpoint", cfg.listen]
        if cfg.halt_at is not None:
            cmd += ["--halt-at", str(cfg.halt_at)]
        if cfg.freeze_at is not None:
            cmd += ["--freeze-at", str(cfg.freeze_at)]
        if cfg.silence_s is not None:
            cmd += ["--silence", str(cfg.silence_s)]
        for at, jid in cfg.join_due:
            cmd += ["--join-due", f"{at}:{jid}"]
        for c in cfg.connect:
            cmd += ["--connect", c]
        if cfg.rate_hz:
            cmd += ["--rate", str(cfg.rate_hz)]  # instant 0's time comes once all are up
        if cfg.formation_steps is not None:
            cmd += ["--max-steps", str(cfg.formation_steps)]
        if self.key_file is not None:
            cmd += ["--key", str(self.key_file)]
        if cfg.zenoh_config is not None:
            cmd += ["--zenoh-config", str(cfg.zenoh_config)]
        if cfg.join_after is not None:
            cmd += ["--join-after", str(cfg.join_after), "--join-at", str(cfg.join_at)]
        if cfg.bare:
            cmd += ["--bare"]
        cmd += ["--gathered"]  # (this launcher reads their logs)
        return cmd + list(self.robot_args.get(cfg.robot, ()))

    def _spawn(self, cfg: NodeConfig) -> None:
        """Start robot ``cfg.robot``: its own process, or a thread on the loopback hub."""
        rid = cfg.robot
        if self.hub is not None:
            self.procs[rid] = RobotThread(cfg, self.hub)
            return
        cmd = self._command(cfg)
        if self.sim_hosts is not None:  # (``ip netns exec`` execs it: the same pid)
            cmd = self.sim_hosts.prefix(self._host(rid)) + cmd
        env = {**os.environ, "POLYFORM_LAUNCHER_PID": str(os.getpid())}
        err = open(self.log_dir / f"robot-{rid}.stderr", "wb")
        self.procs[rid] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                           stdout=subprocess.DEVNULL, stderr=err, env=env,
                                           start_new_session=True)
        err.close()

    def _host(self, rid: int) -> int:
        """The simulated host of robot ``rid``: the ring cut into ``hosts`` segments (a
        joiner on its predecessor's)."""
        if rid >= self.n:
            rid = self.joins[self.join_ids.index(rid)].robot
        return rid * self.hosts // self.n

    def _up(self, rid: int) -> list:
        """Where robot ``rid`` connects first: its host's router, the router, or the
        launcher (a mesh)."""
        if self.sim_hosts is not None:
            return [self.sim_hosts.router(self._host(rid))]
        return [self.me] if self.me is not None else [self.router] if self.router else []

    def start(self) -> None:
        joins = self.joins
        count = self.n + len(joins)
        self.me = None
        if self.hub is not None:
            eps, me = [None] * count, None
            self.bus = self.hub.transport()
        elif self.hosts:  # every host its own router, its robots its clients
            from .hosts import SimulatedHosts

            self.sim_hosts = SimulatedHosts(self.hosts).open()
            self.routers = self.sim_hosts.start_routers(self.log_dir)
            eps, me, self.router = [None] * count, None, self.sim_hosts.router(0)
            self.bus = ZenohTransport(None, [self.router], self.zenoh_config)
        elif self.router is not None:  # everyone a client of one router
            ep = self.router or f"tcp/{LOOPBACK}:{free_ports(1)[0]}"
            if not self.router:
                self.router_session = open_router([ep])
            eps, me, self.router = [None] * count, None, ep
            self.bus = ZenohTransport(None, [ep], self.zenoh_config)
        else:
            eps = [f"tcp/{LOOPBACK}:{p}" for p in free_ports(count + 1)]
            me = eps.pop()
            self.bus = ZenohTransport(me, [], self.zenoh_config)
        self.me = me
        self._station()
        for i in range(self.n):
            self._spawn(self._config(i, eps[i], self._up(i) + [e for e in eps[:i] if e], None))
        for j, (x, rid) in enumerate(zip(joins, self.join_ids)):
            self._spawn(self._config(rid, eps[self.n + j],
                                     self._up(rid) + [e for e in eps[:self.n + j] if e], x))
        self.endpoints = (eps + [me] if me is not None else
                          [self.sim_hosts.router(h) for h in range(self.hosts)]
                          if self.sim_hosts is not None else [self.router] if self.router
                          else [])

    def _station(self) -> None:
        """The ground station on the open bus: its token, the reports it reads, what it
        announces (and answers for late robots), a live view's watch."""
        b = self.bus
        self.token = b.token(self.keys.alive("launcher"))
        self.sub = b.subscribe(self.keys.report, self.box.put)
        # a stuck robot must not stop the launcher: robots ask again for what they missed
        self.ctl = b.publisher(self.keys.control, lossy=True)
        self.announced: dict[str, bytes] = {}
        self.qbl = b.serve(self.keys.control, lambda: list(self.announced.values()))
        # a live view watching (``progress.frame`` and ``progress.event``): served from what
        # the robots publish
        self.views = [self.progress] if hasattr(self.progress, "frame") else []
        if self.ros2 is not None:  # ROS 2 topics and services on the same session
            from .ros2 import Ros2Bridge

            self.bridge = Ros2Bridge(b.session, self.ros2, name="polyform_ground")
            self.views.append(self.bridge)
        self.watch = (BusWatch(b, self.keys, self.sc, self.key, keep=False,
                               mission=bool(self.faults)) if self.views else None)

    def _announce(self, kind: str, step: int) -> None:
        payload = wire.encode(wire.Control(swarm=self.keys.swarm, kind=kind, step=int(step)),
                              self.key)
        self.announced[kind] = payload
        self.ctl(payload)

    # --- the ground station
    def _reports(self, timeout: float) -> None:
        m = self.ring.m
        for payload in self.box.take(timeout):
            msg = wire.decode(payload, self.key)
            if isinstance(msg, str) or not isinstance(msg, wire.Report) or \
                    wire.check(msg, self.keys.swarm, None) is not None:
                continue
            self.reports.append({"robot": msg.sender, "kind": msg.kind, "instant": msg.step,
                                 "value": msg.value, "t": msg.t})
            if msg.kind == "bound" and self.K is None and msg.value > self.P:
                self.P = msg.value
                self._announce("horizon", self.P)
            elif msg.kind == "final" and self.K is None:
                self.finals[msg.sender] = (msg.step, msg.value)
                if len(self.finals) == m:
                    K = max(s for s, _ in self.finals.values())
                    if self.rate:
                        K = max(K, int((time.time() - self.start_at) * self.rate) + RATE_LEAD)
                    self.K = K
                    self._announce("switch", K)
                    early = [x for x in self.faults if x.step <= K]
                    if early:
                        self._too_early(early[0], K)
            elif msg.kind == "halted":
                self._halted(msg.sender, msg.step)
            elif msg.kind == "frozen" and msg.sender not in self.frozen:
                self._froze(msg.sender, msg.step, msg.t)
            elif msg.kind == "early" and msg.sender in self.join_ids:
                self._too_early(self.joins[self.join_ids.index(msg.sender)], self.K)
            else:
                self._other(msg)

    def _other(self, msg) -> None:
        """A report the launcher itself does not act on (a ground station alone does)."""

    def _too_early(self, x: Fault, K: int | None) -> None:
        when = (f"which came at instant {K}" if K is not None else
                f"and this swarm had not switched by instant {x.step}")
        raise InputError(f"--{x.kind} {x.robot}@{x.step}: robot processes handle kills and "
                         f"joins only after the phase switch, {when}; give a later instant "
                         "(instants count from the start)")

    def _halted(self, rid: int, k: int) -> None:
        """A lockstep kill: the robot stopped before instant ``k``; now kill it."""
        if self.K is None or k <= self.K:
            self._too_early(next(x for x in self.faults if x.kind == "kill" and
                                 x.robot == rid), self.K)
        if rid in self.killed:
            return
        self.procs[rid].kill()  # SIGKILL
        self.killed[rid] = {"t": time.time(), "seen_instant": k}

    def _froze(self, rid: int, k: int, t: float) -> None:
        """Robot ``rid`` stopped itself (lockstep) or was stopped before instant ``k``."""
        if self.K is None or k <= self.K:
            self._too_early(next(x for x in self.faults if x.kind == "freeze" and
                                 x.robot == rid), self.K)
        wake = next(x.wake for x in self.faults if x.kind == "freeze" and x.robot == rid)
        self.frozen[rid] = {"t": t, "seen_instant": k, "wake": wake, "woken": None}

    def _kills(self) -> None:
        """On the wall clock: kill (or stop) each robot whose kill (or freeze) is due, once
        its messages reach the instant (in lockstep the robot halts or stops at its instant
        itself, ``_halted``, ``_froze``); and wake each frozen robot whose time has come."""
        for rid, f in self.frozen.items():
            if f["wake"] is not None and f["woken"] is None and \
                    time.time() >= f["t"] + f["wake"]:
                self.procs[rid].send_signal(signal.SIGCONT)
                f["woken"] = time.time()
        if self.K is None or not self.rate:
            return
        for x in self.faults:
            if x.kind not in ("kill", "freeze") or x.robot in self.killed or \
                    x.robot in self.frozen:
                continue
            seen = self._watching.setdefault(x.robot, [self._watch(x.robot), -1])
            if seen[1] >= x.step:
                if x.kind == "kill":
                    self.procs[x.robot].kill()
                    self.killed[x.robot] = {"t": time.time(), "seen_instant": seen[1]}
                else:
                    self.procs[x.robot].send_signal(signal.SIGSTOP)
                    self._froze(x.robot, seen[1] + 1, time.time())

    def _watch(self, rid: int):
        def seen(payload, rid=rid):
            msg = wire.decode(payload, self.key)
            if isinstance(msg, wire.Instant):
                self._watching[rid][1] = max(self._watching[rid][1], msg.step)
        return self.bus.subscribe(self.keys.robot(rid), seen)

    def _start_clock(self) -> None:
        """A rate-driven swarm: once every robot's token is up, announce the wall-clock time
        of instant 0 (in milliseconds), a moment ahead."""
        if not self.rate or self.start_at is not None:
            return
        up = self.bus.alive(self.keys.alive("*"), 0.5)
        if len(up) >= self._expected() + 1:  # and the launcher's own
            self.start_at = time.time() + 0.5
            self._announce("start", int(self.start_at * 1000))

    def _expected(self) -> int:
        """How many robots this swarm starts with."""
        return len(self.procs)

    def wait(self) -> None:
        """Run the ground station until every robot process has ended."""
        self._watching: dict = {}
        shown, anchor = 0, self.ring.anchor
        if self.progress is not None:  # the anchor's instant: one message an instant
            self._watching[anchor] = [self._watch(anchor), -1]
        t_end = time.monotonic() + self.timeout
        while True:
            self._start_clock()
            self._reports(0.02)
            self._kills()
            self._show()
            if self.progress is not None and self._watching[anchor][1] > shown:
                self.progress(self._watching[anchor][1] - shown)
                shown = self._watching[anchor][1]
            # a frozen robot is out of the run (once woken, it leaves of itself)
            running = {i: p for i, p in self.procs.items() if p.poll() is None and
                       (i not in self.frozen or self.frozen[i]["woken"])}
            failed = {i: p.returncode for i, p in self.procs.items()
                      if p.returncode not in (None, 0) and i not in self.killed
                      and i not in self.frozen}
            if failed:
                i, rc = sorted(failed.items())[0]
                why = self._why(i) or f"exit status {rc}"
                raise SwarmError(f"robot {i} failed: {why}")
            if not running:
                self._show(last=True)
                return
            if time.monotonic() > t_end:
                raise SwarmError(f"the swarm did not finish within {self.timeout:.0f} s")

    def _show(self, last: bool = False) -> None:
        """The watchers' newest frame and events; a ROS 2 ``land`` ends the swarm a few
        instants ahead (every robot stops at that instant)."""
        if self.watch is None:
            return
        self.watch.show(self.views, last)
        if self.bridge is not None and self.bridge.stop_requested() and not self.stopping:
            # far enough ahead that no robot is past it when the word comes: half a second
            # of the swarm's pace so far
            self.stopping = True
            now, k = time.monotonic(), max(self.watch.newest, 0)
            pace = k / max(now - self.started_at, 1e-3)
            self._announce("stop", k + STOP_LEAD + int(0.5 * pace))

    def _why(self, rid: int) -> str | None:
        """A failed robot's last word: its stderr's last line (a process), or why its summary
        says it ended, or the exception it crashed with (a thread)."""
        crashed = getattr(self.procs.get(rid), "why", None)
        if crashed is not None:
            return crashed
        path = self.log_dir / f"robot-{rid}.stderr"
        if path.exists():
            lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
            return lines[-1] if lines else None
        path = self.log_dir / f"robot-{rid}.json"
        return json.loads(path.read_text()).get("why") if path.exists() else None

    def stop(self) -> None:
        """End every robot still running (SIGTERM, then SIGKILL) and the transport."""
        for i, p in self.procs.items():
            if p.poll() is None:  # (a stopped process takes only SIGKILL at once)
                p.send_signal(signal.SIGKILL if i in self.frozen else signal.SIGTERM)
        t_end = time.monotonic() + 3.0
        for p in self.procs.values():
            try:
                p.wait(max(0.0, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None
        if self.bus is not None:
            try:
                self.bus.close()
            except Exception:  # noqa: BLE001 - already closed
                pass
            self.bus = None
        if self.router_session is not None:
            self.router_session.close()
            self.router_session = None
        self._stop_hosts()

    def _stop_hosts(self) -> None:
        """The hosts' routers ended, then the hosts removed."""
        for p in self.routers:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.routers:
            try:
                p.wait(3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.routers = []
        if self.sim_hosts is not None:
            self.sim_hosts.close()
            self.sim_hosts = None


def run_swarm(scenario, *, rate: float | None = None, faults=(), formation_steps=None,
              key_file=None, zenoh_config=None, timeout: float = 600.0,
              wait_timeout: float = 10.0, name: str | None = None, force: bool = False,
              progress=None, on_start=None, transport: str = "zenoh",
              robot_args: dict | None = None, ros2=None, router=None,
              hosts: int | None = None, silence: float = 2.0) -> SwarmResult:
    """Run a scenario with one process per robot (lockstep unless ``rate`` Hz is given).

    ``transport``: one of ``TRANSPORTS`` (``zenoh``: a process per robot; ``loopback``: every
    robot a thread of this process, the same robot program, in lockstep). ``router``: the
    robots and the ground station are clients of a Zenoh router, this endpoint's (``""``: one
    the launcher starts on loopback), instead of a mesh of peers. ``hosts``: the robots run
    on that many simulated hosts (network namespaces, ``runtime.hosts``; root), a router on
    each, every message between hosts signed (a key of the run's own unless ``key_file``).
    ``silence``: the silence limit [s]: a robot silent that long (frozen) is taken as gone
    (the lease of its Zenoh session).
    ``faults``: ``Fault`` kills and joins (``parse_fault``). ``formation_steps`` replaces the
    formation's ``max_steps``. ``key_file``: every message carries an HMAC under that key.
    ``on_start``: called once every process is started, with a dict of the swarm's name, its
    Zenoh endpoints (the launcher's last), the robots' pids, the hosts' routers' pids, the
    ``SimulatedHosts`` and the loopback hub (``None`` over Zenoh), for tools and tests that
    join the swarm from outside. ``robot_args``: more of ``polyform robot``'s options for some robots (id ->
    list), e.g. ``--record``.
    ``ros2``: a namespace: the ground station publishes every robot's pose and the counts as
    ROS 2 topics there and serves ``land`` (``runtime.ros2.Ros2Bridge``).

    Raises
    ------
    InputError : the scenario or a fault cannot run (one line).
    SwarmError : a robot gave up or the run timed out (every process is ended first).

    Examples
    --------
    >>> res = run_swarm("triangle-7")  # doctest: +SKIP
    >>> [c["estimate"] for c in res.summary()["chains"]]  # doctest: +SKIP
    [2, 3, 2]
    """
    sc = load_scenario(scenario)
    if formation_steps is not None:
        if formation_steps < 1:
            raise InputError(f"--max-steps must be >= 1, got {formation_steps}")
        sc = sc.replace(formation={"max_steps": int(formation_steps)})
    kind = TRANSPORTS.get(transport)
    ros2 = _check_ros2(ros2, kind)
    ring, r_star, checks = _check(sc, faults := list(faults), force)
    _check_transport(kind, ring.n + sum(x.kind == "join" for x in faults), rate, zenoh_config,
                     router, key_file, hosts, ring.n, (silence, wait_timeout),
                     any(x.kind == "freeze" for x in faults))
    log_dir = Path(tempfile.mkdtemp(prefix="polyform-swarm-"))
    key_file = _run_key(key_file, log_dir) if hosts else key_file  # off loopback: signed
    spec = _spec(scenario, sc, log_dir)
    name = name or f"s{os.getpid()}x{int(time.time() * 1e3) % 10**8}"
    L = _Launcher(sc, spec, rate=rate, faults=faults, formation_steps=formation_steps,
                  key_file=key_file, zenoh_config=zenoh_config, timeout=timeout,
                  wait_timeout=wait_timeout, name=name, log_dir=log_dir, progress=progress,
                  transport=kind, robot_args=robot_args, ros2=ros2, router=router,
                  hosts=hosts, silence=silence)
    t0 = time.time()
    try:
        L.start()
        if on_start is not None:
            on_start({"swarm": L.keys.swarm, "endpoints": list(L.endpoints),
                      "pids": {i: p.pid for i, p in L.procs.items()}, "hub": L.hub,
                      "routers": [p.pid for p in L.routers], "hosts": L.sim_hosts})
        L.wait()
    finally:
        L.stop()
    try:
        ids = list(L.procs)
        logs = _gather(log_dir, ids)
        if L.K is None:
            raise SwarmError("the robots ended before the phase switch")
        pids = [L.procs[i].pid for i in ids] if kind.processes else []
        return assemble(sc, ring, r_star, checks, logs, L,
                        _transport(kind, rate, zenoh_config, key_file, L.router,
                                   L.endpoints if hosts else None),
                        pids, 0 if kind.processes else len(ids), t0)
    finally:
        shutil.rmtree(log_dir, ignore_errors=True)
