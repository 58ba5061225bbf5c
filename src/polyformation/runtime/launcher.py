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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.scenario import Scenario, load_scenario
from ..model.analysis import require_stable
from ..model.topology import check_events
from . import wire
from .node import LOG_COLUMNS, read_log
from .transport import LOOPBACK, Keys, Mailbox, free_ports, open_session, require_zenoh
from ..sim.engine import first_ok_for_good, law_gains
from ..sim.simulation import record_frames, scenario_checks

__all__ = ["Fault", "parse_fault", "run_swarm", "run_bare_ring", "equal_chains", "SwarmResult",
           "SwarmError"]

C = {name: i for i, name in enumerate(LOG_COLUMNS)}
#: Instants of lead the launcher gives a rate-driven swarm for the phase switch.
RATE_LEAD = 3
#: Seconds of start-up a robot is allowed per robot process of the swarm (besides the
#: wait timeout): a first robot waits for the last to start.
STARTUP_S_PER_ROBOT = 2.0


#: Memory of one robot process: its largest proportional set size over a run, 94.4 to 94.9 MB
#: measured for triangle-7's 7 processes (RSS 189 MB; ``python benchmarks/bench_swarm.py
#: --memory`` measures it).
ROBOT_PROCESS_MB = 95
#: Open files the launcher holds per robot process (a port probed at start, then the robot's
#: Zenoh link), besides its own.
LAUNCHER_FILES_PER_ROBOT, LAUNCHER_FILES = 2, 64


def available_memory() -> tuple[int, str]:
    """Bytes of memory this process and its children may still take, and what sets it: the
    kernel's ``MemAvailable``, or a cgroup's limit less its use when that is smaller."""
    best, what = None, "this machine's available memory"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                best = int(line.split()[1]) * 1024
    except OSError:
        pass
    for limit, used in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                        ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                         "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            text = Path(limit).read_text().strip()
            if text == "max" or int(text) >= 2**60:
                continue
            left = int(text) - int(Path(used).read_text().strip())
        except (OSError, ValueError):
            continue
        if best is None or left < best:
            best, what = left, f"the memory limit of this process's cgroup ({limit})"
    return (best if best is not None else 2**62), what


def open_files_limit(want: int) -> int:
    """The launcher's limit on open files, raised towards ``want`` (up to the hard limit)
    when it is lower."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < want:
        new = want if hard == resource.RLIM_INFINITY else min(want, hard)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (new, hard))
            soft = new
        except (ValueError, OSError):
            pass
    return sys.maxsize if soft == resource.RLIM_INFINITY else int(soft)


def check_capacity(processes: int, memory=None, open_files=None) -> None:
    """Refuse, before anything starts, a swarm this machine cannot hold: more robot processes
    than the launcher's open files allow or than the memory left holds
    (``ROBOT_PROCESS_MB`` each). One line naming the limit and what to do instead.

    Examples
    --------
    >>> check_capacity(7)
    >>> check_capacity(300, memory=(4 * 2**30, "a 4 GB limit"))
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: 300 robot processes need about 27.8 GB (95 MB each, as measured), but a 4 GB limit leaves 4.0 GB: this machine holds at most 43; run fewer robots, or run the whole ring in one process with `polyform run`
    """
    files = LAUNCHER_FILES + LAUNCHER_FILES_PER_ROBOT * processes
    have = open_files_limit(files) if open_files is None else open_files
    if files > have:
        raise InputError(f"{processes} robot processes need about {files} open files in the "
                         f"launcher, but its limit is {have} (ulimit -n); raise the limit, or "
                         "run fewer robots (`polyform run` runs the whole ring in one process)")
    left, what = available_memory() if memory is None else memory
    per = ROBOT_PROCESS_MB * 2**20
    if processes * per > left:
        raise InputError(f"{processes} robot processes need about "
                         f"{processes * per / 2**30:.1f} GB ({ROBOT_PROCESS_MB} MB each, as "
                         f"measured), but {what} leaves {left / 2**30:.1f} GB: this machine "
                         f"holds at most {int(left // per)}; run fewer robots, or run the whole "
                         "ring in one process with `polyform run`")


class SwarmError(RuntimeError):
    """The swarm did not finish (a robot gave up, the run timed out)."""


@dataclass(frozen=True)
class Fault:
    """``--kill ROBOT@STEP`` or ``--join AFTER@STEP``. STEP is an instant counted from the
    start (instant 0 is the first of the estimation phase), as ``run --crash`` counts; it must
    come after the phase switch."""

    kind: str
    robot: int
    step: int


def parse_fault(kind: str, text: str) -> Fault:
    """``"3@200"`` -> ``Fault(kind, 3, 200)`` (one clear line if malformed).

    Examples
    --------
    >>> parse_fault("kill", "3@200")
    Fault(kind='kill', robot=3, step=200)
    """
    robot, at, step = text.partition("@")
    try:
        r, s = int(robot), int(step)
    except ValueError:
        raise InputError(f"--{kind} must be ROBOT@STEP with integers, got {text!r}") from None
    if not at or r < 0 or s < 0:
        raise InputError(f"--{kind} must be ROBOT@STEP with ROBOT, STEP >= 0, got {text!r}")
    return Fault(kind, r, s)


@dataclass
class SwarmResult:
    """What a swarm run produced: ``result`` (``RunResult`` or ``MissionResult``, built from the
    robots' logs) and ``info`` (the runtime's own keys: transport, processes, pids, rounds per
    second, messages, events)."""

    result: object
    info: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {**self.result.summary(), **self.info}

    def save(self, directory, figures: bool = True):
        """The result's files (as ``polyform run`` writes them), with ``summary.json`` holding
        the swarm's keys too, and each robot's own record in ``robots.json``."""
        from ..io.files import atomic_write_bytes

        written = self.result.save(directory, figures=figures)
        d = Path(directory)
        atomic_write_bytes(d / "summary.json",
                           (json.dumps(self.summary(), indent=2) + "\n").encode())
        robots = d / "robots.json"
        atomic_write_bytes(robots, (json.dumps(getattr(self, "logs", {}), indent=1,
                                               default=str) + "\n").encode())
        return [*written, robots]


def _check(sc: Scenario, faults, force: bool):
    if sc.is_mission:
        raise InputError("swarm runs a scenario without [perturbations] or [[events]] (the "
                         "network brings its own; faults come from --kill and --join)")
    ring, r_star = sc.ring(), sc.desired_r_star()
    checks = scenario_checks(sc)
    if not force:
        require_stable(ring, checks)
    events = [{"step": x.step, "leave": x.robot} if x.kind == "kill" else
              {"step": x.step, "join": {"after": x.robot, "position": [0.0, 0.0]}}
              for x in faults]
    check_events(ring, r_star, events)  # an impossible kill or join: one line, up front
    return ring, r_star, checks


class _Launcher:
    """The processes, the ground station and the bookkeeping of one swarm run."""

    def __init__(self, sc, spec, *, rate, faults, formation_steps, key_file, zenoh_config,
                 timeout, wait_timeout, name, log_dir, progress, bare=False):
        self.bare = bare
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
        self.procs: dict[int, subprocess.Popen] = {}
        self.killed: dict[int, dict] = {}
        self.finals: dict[int, tuple[int, int]] = {}
        self.reports: list[dict] = []
        self.P, self.K = 0, None
        self.session = None
        self.start_at = None
        self.joins = [x for x in self.faults if x.kind == "join"]
        self.join_ids = [self.n + j for j in range(len(self.joins))]  # the joiners' ids
        # robots start one after another (about a second each on 2 cores): the first waits
        # for the last to appear
        self.startup_timeout = self.wait_timeout + STARTUP_S_PER_ROBOT * (
            self.n + len(self.joins))

    # --- processes
    def _command(self, rid: int, endpoint: str, connect, join: Fault | None) -> list[str]:
        cmd = [sys.executable, "-m", "polyformation", "robot", "--swarm", self.keys.swarm,
               "--id", str(rid), str(self.spec), "--endpoint", endpoint,
               "--log-dir", str(self.log_dir), "--wait-timeout", str(self.wait_timeout),
               "--startup-timeout", str(self.startup_timeout)]
        if not self.rate:  # lockstep: every fault takes effect at exactly its instant
            for x in self.faults:
                if x.kind == "kill" and x.robot == rid:
                    cmd += ["--halt-at", str(x.step)]
            for x, jid in zip(self.joins, self.join_ids):
                if x.robot == rid:
                    cmd += ["--join-due", f"{x.step}:{jid}"]
        for c in connect:
            cmd += ["--connect", c]
        if self.rate:
            cmd += ["--rate", str(self.rate)]  # instant 0's time comes once all are up
        if self.formation_steps is not None:
            cmd += ["--max-steps", str(self.formation_steps)]
        if self.key_file is not None:
            cmd += ["--key", str(self.key_file)]
        if self.zenoh_config is not None:
            cmd += ["--zenoh-config", str(self.zenoh_config)]
        if join is not None:
            cmd += ["--join-after", str(join.robot), "--join-at", str(join.step)]
        if self.bare:
            cmd += ["--bare"]
        return cmd

    def _spawn(self, rid, cmd) -> None:
        env = {**os.environ, "POLYFORM_LAUNCHER_PID": str(os.getpid())}
        err = open(self.log_dir / f"robot-{rid}.stderr", "wb")
        self.procs[rid] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                           stdout=subprocess.DEVNULL, stderr=err, env=env,
                                           start_new_session=True)
        err.close()

    def start(self) -> None:
        joins = self.joins
        ports = free_ports(self.n + len(joins) + 1)
        eps = [f"tcp/{LOOPBACK}:{p}" for p in ports]
        me = eps[-1]
        self.session = open_session(me, [], self.zenoh_config)
        zenoh = require_zenoh()
        s = self.session
        self.token = s.liveliness().declare_token(self.keys.alive("launcher"))
        self.sub = s.declare_subscriber(self.keys.report,
                                        lambda x: self.box.put(x.payload.to_bytes()))
        # a stuck robot must not stop the launcher: robots ask again for what they missed
        self.ctl = s.declare_publisher(self.keys.control,
                                       congestion_control=zenoh.CongestionControl.DROP,
                                       reliability=zenoh.Reliability.RELIABLE)
        self.announced: dict[str, bytes] = {}
        self.qbl = s.declare_queryable(self.keys.control, self._answer)
        self.zenoh = zenoh
        for i in range(self.n):
            self._spawn(i, self._command(i, eps[i], [me] + eps[:i], None))
        for j, (x, rid) in enumerate(zip(joins, self.join_ids)):
            self._spawn(rid, self._command(rid, eps[self.n + j], [me] + eps[:self.n + j], x))
        self.endpoints = eps

    def _answer(self, query) -> None:
        for payload in list(self.announced.values()):
            query.reply(self.keys.control, payload)

    def _announce(self, kind: str, step: int) -> None:
        payload = wire.encode(wire.Control(swarm=self.keys.swarm, kind=kind, step=int(step)),
                              self.key)
        self.announced[kind] = payload
        self.ctl.put(payload)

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
            elif msg.kind == "early" and msg.sender in self.join_ids:
                self._too_early(self.joins[self.join_ids.index(msg.sender)], self.K)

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
        os.kill(self.procs[rid].pid, signal.SIGKILL)
        self.killed[rid] = {"t": time.time(), "seen_instant": k}

    def _kills(self) -> None:
        """On the wall clock: kill each robot whose kill is due, once its messages reach the
        instant (in lockstep the robot halts at its instant itself, ``_halted``)."""
        if self.K is None or not self.rate:
            return
        for x in self.faults:
            if x.kind != "kill" or x.robot in self.killed:
                continue
            seen = self._watching.setdefault(x.robot, [self._watch(x.robot), -1])
            if seen[1] >= x.step:
                os.kill(self.procs[x.robot].pid, signal.SIGKILL)
                self.killed[x.robot] = {"t": time.time(), "seen_instant": seen[1]}

    def _watch(self, rid: int):
        def seen(sample, rid=rid):
            msg = wire.decode(sample.payload.to_bytes(), self.key)
            if isinstance(msg, wire.State):
                self._watching[rid][1] = max(self._watching[rid][1], msg.step)
        return self.session.declare_subscriber(self.keys.robot(rid), seen)

    def _start_clock(self) -> None:
        """A rate-driven swarm: once every robot's token is up, announce the wall-clock time
        of instant 0 (in milliseconds), a moment ahead."""
        if not self.rate or self.start_at is not None:
            return
        up = [r for r in self.session.liveliness().get(self.keys.alive("*"), timeout=0.5)
              if r.ok is not None]
        if len(up) >= len(self.procs) + 1:  # and the launcher's own
            self.start_at = time.time() + 0.5
            self._announce("start", int(self.start_at * 1000))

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
            if self.progress is not None and self._watching[anchor][1] > shown:
                self.progress(self._watching[anchor][1] - shown)
                shown = self._watching[anchor][1]
            running = {i: p for i, p in self.procs.items() if p.poll() is None}
            failed = {i: p.returncode for i, p in self.procs.items()
                      if p.returncode not in (None, 0) and i not in self.killed}
            if failed:
                i, rc = sorted(failed.items())[0]
                why = self._why(i) or f"exit status {rc}"
                raise SwarmError(f"robot {i} failed: {why}")
            if not running:
                return
            if time.monotonic() > t_end:
                raise SwarmError(f"the swarm did not finish within {self.timeout:.0f} s")

    def _why(self, rid: int) -> str | None:
        path = self.log_dir / f"robot-{rid}.stderr"
        if path.exists():
            lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
            return lines[-1] if lines else None
        return None

    def stop(self) -> None:
        """End every robot process still running (SIGTERM, then SIGKILL) and the session."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + 3.0
        for p in self.procs.values():
            try:
                p.wait(max(0.0, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self.session is not None:
            try:
                self.session.close()
            except Exception:  # already closed
                pass
            self.session = None


# --- what the robots left
def _gather(log_dir: Path, ids) -> dict:
    """Every robot's log rows, events and end summary."""
    out = {}
    for rid in ids:
        log = log_dir / f"robot-{rid}.log"
        rows = read_log(log) if log.exists() else np.zeros((0, len(LOG_COLUMNS)))
        ev_path = log_dir / f"robot-{rid}.events.jsonl"
        events = ([json.loads(ln) for ln in ev_path.read_text().splitlines() if ln.strip()]
                  if ev_path.exists() else [])
        end_path = log_dir / f"robot-{rid}.json"
        end = json.loads(end_path.read_text()) if end_path.exists() else None
        out[rid] = {"rows": rows, "events": events, "end": end}
    return out


def _plain_result(sc, ring, r_star, checks, logs, K: int):
    """The ``RunResult`` of a swarm without faults, as ``polyform run`` makes it."""
    from ..sim.simulation import result_from_instants

    n, m = ring.n, ring.m
    rows = [logs[i]["rows"] for i in range(n)]
    T = min(len(r) for r in rows)
    Q = np.stack([r[:T, [C["qx"], C["qy"]]] for r in rows], axis=1)
    V = np.stack([r[:T, [C["vx"], C["vy"]]] for r in rows], axis=1)
    est_of = [ring.estimator_of(i) for i in range(m)]
    value = np.stack([rows[s][:K + 1, C["value"]] for s in est_of], axis=1)
    ratio = np.stack([rows[s][:K + 1, C["ratio"]] for s in est_of], axis=1)
    estimate = np.array([int(rows[s][K, C["count"]]) for s in est_of])
    stopped = np.full(m, -1)
    for c, s in enumerate(est_of):
        first = [ev for ev in logs[s]["events"] if ev.get("what") == "count"]
        if first and not first[0]["forced"]:
            stopped[c] = first[0]["instant"]
    return result_from_instants(sc, ring, r_star, checks, Q, V, value, ratio, estimate,
                                stopped, K)


def _counters(logs) -> dict:
    sent = received = 0
    dropped: dict[str, int] = {}
    lat, lat_n, lat_max = 0.0, 0, 0.0
    starts, ends, instants, cpu = [], [], [], []
    late = asked = 0
    for rid, g in logs.items():
        end = g["end"]
        if end is None:
            continue
        sent += end["sent"]
        late += end.get("late", 0)
        asked += end.get("asked", 0)
        if end.get("cpu_per_instant_us") is not None:
            cpu.append(end["cpu_per_instant_us"])
        received += end["received"]
        for reason, c in end["dropped"].items():
            dropped[reason] = dropped.get(reason, 0) + c
        if end["latency_mean_s"] is not None:
            lat += end["latency_mean_s"] * end["received"]
            lat_n += end["received"]
            lat_max = max(lat_max, end["latency_max_s"])
        if end["loop_start"] is not None:
            starts.append(end["loop_start"])
            ends.append(end["loop_end"])
            instants.append(end["instant"] - end.get("loop_start_instant", 0))
    # from the instant every robot had done its first (before it they wait for the last to
    # start) to the last one's end
    wall = (max(ends) - max(starts)) if starts else None
    return {"messages_sent": sent, "messages_received": received,
            "messages_dropped": dict(sorted(dropped.items())),
            "latency_mean_ms": 1e3 * lat / lat_n if lat_n else None,
            "latency_max_ms": 1e3 * lat_max if lat_n else None,
            "rounds_per_s": min(instants) / wall if wall else None,
            "stale_inputs": late, "messages_asked_again": asked,
            "cpu_per_instant_us": (float(np.median(cpu)) if cpu else None),
            "run_wall_s": wall}


def run_swarm(scenario, *, rate: float | None = None, faults=(), formation_steps=None,
              key_file=None, zenoh_config=None, timeout: float = 600.0,
              wait_timeout: float = 10.0, name: str | None = None, force: bool = False,
              progress=None, on_start=None) -> SwarmResult:
    """Run a scenario with one process per robot (lockstep unless ``rate`` Hz is given).

    ``faults``: ``Fault`` kills and joins (``parse_fault``). ``formation_steps`` replaces the
    formation's ``max_steps``. ``key_file``: every message carries an HMAC under that key.
    ``on_start``: called once every process is started, with a dict of the swarm's name, its
    Zenoh endpoints (the launcher's last) and the robots' pids (for tools and tests that join
    the swarm from outside).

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
    faults = list(faults)
    ring, r_star, checks = _check(sc, faults, force)
    check_capacity(ring.n + sum(x.kind == "join" for x in faults))
    require_zenoh()
    log_dir = Path(tempfile.mkdtemp(prefix="polyform-swarm-"))
    spec = scenario if isinstance(scenario, str) else None
    if spec is not None and Path(spec).exists():
        spec = str(Path(spec).resolve())
    if spec is None:
        spec = str(log_dir / "scenario.json")
        Path(spec).write_text(json.dumps(sc.model_dump(mode="json", exclude_none=True)))
    name = name or f"s{os.getpid()}x{int(time.time() * 1e3) % 10**8}"
    L = _Launcher(sc, spec, rate=rate, faults=faults, formation_steps=formation_steps,
                  key_file=key_file, zenoh_config=zenoh_config, timeout=timeout,
                  wait_timeout=wait_timeout, name=name, log_dir=log_dir, progress=progress)
    t0 = time.time()
    try:
        L.start()
        if on_start is not None:
            on_start({"swarm": L.keys.swarm, "endpoints": list(L.endpoints),
                      "pids": {i: p.pid for i, p in L.procs.items()}})
        L.wait()
    finally:
        L.stop()
    try:
        ids = list(L.procs)
        logs = _gather(log_dir, ids)
        if L.K is None:
            raise SwarmError("the robots ended before the phase switch")
        if not faults:
            result = _plain_result(sc, ring, r_star, checks, logs, L.K)
        else:
            result = _mission_result(sc, ring, r_star, logs, L)
        info = {"transport": _transport(rate, zenoh_config, key_file), "processes": len(ids),
                "pids": [L.procs[i].pid for i in ids], **_counters(logs),
                "events": _events(L, logs, result), "switch_instant": L.K,
                "estimation_steps": L.K,
                "wall_s": time.time() - t0}
        out = SwarmResult(result, info)
        out.logs = {i: {"events": g["events"], "end": g["end"]} for i, g in logs.items()}
        return out
    finally:
        shutil.rmtree(log_dir, ignore_errors=True)


def _transport(rate, zenoh_config, key_file) -> dict:
    return {"middleware": "zenoh", "mode": "peer" if zenoh_config is None else "config file",
            "endpoints": f"tcp/{LOOPBACK}" if zenoh_config is None else "from the file",
            "scouting": "off" if zenoh_config is None else "from the file",
            "time": "lockstep" if not rate else f"rate {rate:g} Hz",
            "hmac": key_file is not None, "serializer": "msgpack (msgspec)",
            "schema": wire.SCHEMA}


def _ring_order(anchor: int, succ: dict, vertex: dict):
    """Ring order from the anchor by successor pointers, and its vertex robots (``None`` if the
    pointers do not close a ring, as for an instant in the middle of a repair)."""
    order, j = [anchor], succ.get(anchor)
    while j is not None and j != anchor and len(order) <= len(succ):
        order.append(j)
        j = succ.get(j)
    if j != anchor:
        return None
    return order, [r for r in order if vertex.get(r)]


def _topology_at(rows_at: dict):
    """Order and vertex robots from one instant's rows (robot id -> row)."""
    anchors = [r for r, row in rows_at.items() if row[C["anchor"]] > 0]
    if len(anchors) != 1:
        return None
    succ = {r: int(row[C["succ"]]) for r, row in rows_at.items()}
    vertex = {r: bool(row[C["vertex"]]) for r, row in rows_at.items()}
    return _ring_order(anchors[0], succ, vertex)


def _mission_result(sc, ring, r_star, logs, L):
    """A ``MissionResult`` of a swarm with faults, from instant 0 (the formation starts at
    the switch, ``K``), as the mission engine gives one."""
    from ..model.perturb import Perturbations
    from ..sim.mission import MissionResult

    K, f = L.K, sc.formation
    ids = sorted(logs)
    cap = max(ids) + 1
    end = max(int(g["rows"][-1, C["step"]]) for g in logs.values() if len(g["rows"]))
    T = end + 1
    Q = np.full((T, cap, 2), np.nan)
    V = np.full((T, cap, 2), np.nan)
    at: list[dict] = [dict() for _ in range(T)]
    for rid, g in logs.items():
        rows = g["rows"]
        idx = rows[:, C["step"]].astype(int)
        Q[idx, rid] = rows[:, [C["qx"], C["qy"]]]
        V[idx, rid] = rows[:, [C["vx"], C["vy"]]]
        for t, row in zip(idx, rows):
            at[t][rid] = row
    err = np.full(T, np.inf)
    topo, order, verts = None, list(range(ring.n)), list(ring.vertices)
    r_star_list = np.asarray(r_star, dtype=float).tolist()
    topologies, topology_at, counting = [], np.zeros(T, dtype=np.int64), np.zeros(T, dtype=bool)
    for t in range(T):
        sig = tuple(sorted((r, int(row[C["succ"]]), int(row[C["vertex"]]), int(row[C["anchor"]]))
                           for r, row in at[t].items()))
        if sig != topo:
            topo = sig
            got = _topology_at(at[t])
            if got is not None:
                order, verts = got
        now = {"order": [int(r) for r in order], "vertices": [int(v) for v in verts],
               "r_star": r_star_list}
        if not topologies or topologies[-1] != now:
            topologies.append(now)
        topology_at[t] = len(topologies) - 1
        counting[t] = any(int(at[t][v][C["vu"]]) % 2 == 1 for v in verts if v in at[t])
        if t >= K and len(verts) == ring.m and all(v in at[t] for v in verts):
            vq = Q[t, verts]
            err[t] = np.linalg.norm(vq - np.roll(vq, -1, axis=0) - r_star, axis=-1).max()
    every = max(1, (K + f.max_steps) // 1500)
    frames = record_frames(every, T - 1)
    estimates = _estimates(logs)
    events = _mission_events(L, logs, f.dt)
    conv = first_ok_for_good(err < f.tolerance)
    return MissionResult(
        dt=float(f.dt), steps=T - 1, formation_start=K, tolerance=float(f.tolerance),
        perturbations=Perturbations(), events=events, estimates=estimates,
        max_error=err[:, None], converged=np.asarray(conv).reshape(1), q=Q[-1][None],
        v=V[-1][None], record_steps=frames, positions=Q[frames][:, None], order=order,
        vertices=verts, r_star=np.asarray(r_star), initial_order=list(range(ring.n)),
        initial_vertices=list(ring.vertices), name=sc.name, stable=True,
        topologies=topologies, frame_topology=topology_at[frames],
        frame_counting=counting[frames],
        gains=law_gains(f.law, f.alpha, f.dt, f.sigma, getattr(f, "beta", None) or 0.0),
        backend="robot-processes")


def _estimates(logs) -> list[dict]:
    """Every count a vertex robot made, as the mission engine lists them (instants from the
    start)."""
    out = []
    for rid, g in sorted(logs.items()):
        for ev in g["events"]:
            if ev.get("what") != "count":
                continue
            k = ev["instant"]
            start, size = _chain_of(logs, rid, k)
            later = ev.get("phase", 0) == 1
            out.append({"run": 0, "chain": [start, rid], "robots": size,
                        "estimate": ev["estimate"], "value": ev["value"],
                        "started": ev["started"], "stopped": k, "trigger": ev["trigger"],
                        "forced": ev["forced"], "phase": "formation" if later else "estimation"})
    return sorted(out, key=lambda e: (e["phase"] == "formation", e["stopped"]))


def _row(logs, rid: int, k: int):
    """Robot ``rid``'s log row of instant ``k`` (its last one if it has none then)."""
    rows = logs.get(rid, {}).get("rows")
    if rows is None or not len(rows):
        return None
    t = int(k - rows[0, C["step"]])
    if 0 <= t < len(rows) and rows[t, C["step"]] == k:
        return rows[t]
    return rows[-1]


def _chain_of(logs, rid: int, k: int) -> tuple[int, int | None]:
    """The vertex robot that starts the chain ending at ``rid`` at instant ``k``, and the
    chain's size, walking the predecessors in the logs (``(-1, None)`` if they do not lead to
    a vertex robot)."""
    j, size = rid, 0
    while size <= len(logs):
        row = _row(logs, j, k)
        if row is None:
            return -1, None
        j = int(row[C["pred"]])
        size += 1
        prow = _row(logs, j, k)
        if prow is None:
            return -1, None
        if prow[C["vertex"]] > 0:
            return j, size
    return -1, None


def _mission_events(L, logs, dt: float) -> list[dict]:
    """The kills and joins as mission events (instants from the start): ``fault_instant`` is
    the instant the kill took effect (the victim took no part in it), ``instant`` when its
    neighbours repaired the ring (the same instant in lockstep)."""
    out = []
    joins = iter(L.join_ids)
    for x in L.faults:
        if x.kind == "kill":
            kill = L.killed.get(x.robot, {})
            seen = [r for r in L.reports if r["kind"] == "fault" and r["value"] == x.robot]
            fault = kill.get("seen_instant", x.step)
            k = min([r["instant"] for r in seen], default=fault)
            out.append({"instant": int(k), "time": k * dt,
                        "what": f"robot {x.robot} killed (SIGKILL)", "leave": x.robot,
                        "fault_instant": int(fault),
                        "detected_by": sorted(r["robot"] for r in seen),
                        "detected_instants": sorted(r["instant"] for r in seen),
                        "detected_after_ms": sorted(round(1e3 * (r["t"] - kill["t"]), 3)
                                                    for r in seen if kill) or None})
        else:
            rid = next(joins)
            mine = [e for e in logs.get(rid, {}).get("events", []) if e.get("what") == "joined"]
            k = mine[0]["instant"] if mine else x.step
            taken = [{"by": r, "instant": e["instant"]} for r, g in logs.items()
                     for e in g["events"] if e.get("what") == "join" and e.get("robot") == rid]
            out.append({"instant": int(k), "time": k * dt,
                        "what": f"robot {rid} joined behind robot {x.robot}",
                        "join": {"after": x.robot}, "id": rid, "taken_by": taken})
    return sorted(out, key=lambda e: e["instant"])


def _events(L, logs, result) -> list[dict]:
    """The swarm's ``events`` key: each kill and join with the instants its neighbours
    detected it and the formation was back within tolerance."""
    if not L.faults:
        return []
    rec = {r["instant"]: r for r in result.recovery()}
    out = []
    for ev in result.events:
        r = rec.get(ev["instant"], {})
        out.append({**ev, "recovered_instant": r.get("recovered_instant"),
                    "recovery_time_s": r.get("recovery_time")})
    return out


def equal_chains(robots: int, chains: int = 4, formation_steps: int = 2000, radius=3.0):
    """A scenario of ``robots`` robots in ``chains`` equal chains on a regular polygon
    (triangle-7's gains and spread): the rings of the swarm's tests and benchmarks.

    Examples
    --------
    >>> equal_chains(20).ring().chain_sizes.tolist()
    [5, 5, 5, 5]
    """
    from ..io.scenario import scenario_from_dict

    data = load_scenario("triangle-7").model_dump(mode="json", exclude_none=True)
    ang = np.arange(chains) * 2 * np.pi / chains
    poly = np.c_[np.cos(ang), np.sin(ang)] * radius
    data.update(name=f"ring-{robots}", robots=int(robots),
                vertices=[j * robots // chains for j in range(chains)],
                r_star=[list(poly[j] - poly[(j + 1) % chains]) for j in range(chains)])
    data["formation"]["max_steps"] = int(formation_steps)
    return scenario_from_dict(data, source=f"ring-{robots}")


def run_bare_ring(robots: int, steps: int, *, zenoh_config=None, timeout: float = 600.0) -> dict:
    """A bare lockstep ring of ``robots`` processes over the same Zenoh configuration and
    messages as a swarm, each only forwarding a number (no robot program): the yardstick of
    ``benchmarks/bench_swarm.py``. Returns the runtime's counters (``rounds_per_s``, ...).

    Examples
    --------
    >>> run_bare_ring(7, 1000)["processes"]  # doctest: +SKIP
    7
    """
    require_zenoh()
    sc = equal_chains(robots, 3)
    log_dir = Path(tempfile.mkdtemp(prefix="polyform-bare-"))
    spec = str(log_dir / "scenario.json")
    Path(spec).write_text(json.dumps(sc.model_dump(mode="json", exclude_none=True)))
    L = _Launcher(sc, spec, rate=None, faults=[], formation_steps=steps, key_file=None,
                  zenoh_config=zenoh_config, timeout=timeout, wait_timeout=10.0,
                  name=f"bare{os.getpid()}x{int(time.time() * 1e3) % 10**8}", log_dir=log_dir,
                  progress=None, bare=True)
    try:
        L.start()
        L.wait()
    finally:
        L.stop()
    try:
        logs = _gather(log_dir, list(L.procs))
        return {"processes": len(L.procs), **_counters(logs)}
    finally:
        shutil.rmtree(log_dir, ignore_errors=True)
