"""The commands that run robots outside the simulation: ``robot``, ``swarm`` and ``fly``."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Optional

import typer

from ..errors import InputError
from ..io.files import check_writable
from ..model.estimators import STRATEGIES
from ..model.formation_laws import FORMATION_LAWS
from ..runtime.transport import TRANSPORTS
from ..viz.live import Watched
from .common import (FLIGHT_BODIES, LIVE, LIVE_SPEED, RECORD, ROS2, ROS2_CONNECT, _check_outputs,
                     _emit_json, _flight_body, _live_view, _load_any_scenario, _one_line,
                     _parse_arena, _progress, app)
from .printing import _print_packets, print_result


@app.command()
def robot(
    scenario: str = typer.Argument(..., help="TOML file or built-in name (every robot of a "
                                   "swarm runs the same)"),
    swarm: str = typer.Option(..., "--swarm", help="the swarm's name (its Zenoh keys)"),
    robot_id: int = typer.Option(..., "--id", help="this robot's id in the ring"),
    endpoint: Optional[str] = typer.Option(None, help="listen here, e.g. tcp/127.0.0.1:7447"),
    connect: Optional[list[str]] = typer.Option(None, help="connect to this endpoint "
                                                "(repeat); with no --endpoint, this robot is "
                                                "a client of the router it connects to"),
    key: Optional[Path] = typer.Option(None, help="shared key file: HMAC-SHA256 on every "
                                       "message, drop what fails it"),
    zenoh_config: Optional[Path] = typer.Option(None, help="Zenoh JSON5 configuration (TLS, "
                                                "users, routers) instead of loopback peers"),
    log_dir: Optional[Path] = typer.Option(None, help="write this robot's log here"),
    rate: Optional[float] = typer.Option(None, help="run on the wall clock at this rate [Hz] "
                                         "instead of lockstep"),
    start_at: Optional[float] = typer.Option(None, help="with --rate: wall-clock time of "
                                             "instant 0 (seconds since the epoch)"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="formation steps"),
    join_after: Optional[int] = typer.Option(None, help="join the ring behind this robot"),
    join_at: int = typer.Option(0, help="with --join-after: join at this instant (counted "
                                "from the start; after the phase switch)"),
    wait_timeout: float = typer.Option(10.0, help="give up after waiting this long for a "
                                       "neighbour [s], at start-up too"),
    startup_timeout: Optional[float] = typer.Option(None, help="wait this long at start-up "
                                                    "for the neighbours to appear [s] "
                                                    "(default: --wait-timeout)"),
    halt_at: Optional[int] = typer.Option(None, hidden=True, help="lockstep: stop before "
                                          "this instant and wait to be killed"),
    join_due: Optional[list[str]] = typer.Option(None, hidden=True, help="INSTANT:ID: robot "
                                                 "ID joins behind this one at INSTANT"),
    bare: bool = typer.Option(False, hidden=True, help="bare ring for benchmarks"),
    gathered: bool = typer.Option(False, hidden=True, help="the launcher reads --log-dir: "
                                  "no hand-over to a ground station"),
    freeze_at: Optional[int] = typer.Option(None, hidden=True, help="lockstep: stop this "
                                            "process (SIGSTOP) before this instant"),
    silence: float = typer.Option(2.0, help="the silence limit [s]: this robot silent that "
                                  "long (a frozen process) is taken as gone by the others"),
    live: Optional[str] = typer.Option(None, help="serve the swarm to Foxglove as this robot "
                                       "hears it, on PORT or HOST:PORT (host 127.0.0.1; the "
                                       "live extra)"),
    record: Optional[Path] = typer.Option(None, help="write the swarm as this robot hears it "
                                          "as an MCAP file (the live extra)"),
    ros2: Optional[str] = typer.Option(None, "--ros2", help="publish this robot's pose and the "
                                       "counts as ROS 2 topics in rmw_zenoh's format under "
                                       "this namespace, on its own session (the ros2 extra)"),
) -> None:
    """One robot: the robot program in its own process, talking to its two ring neighbours over
    Zenoh (normally started by `polyform swarm`)."""
    from ..runtime.node import NodeConfig, RobotNode, die_with_parent
    from ..runtime.transport import require_secured
    from ..runtime.wire import read_key

    die_with_parent()
    _check_times(rate, wait_timeout, startup_timeout, silence)
    due = _join_due(join_due)
    require_secured([endpoint, *(connect or [])], key, zenoh_config)
    if log_dir is not None:
        check_writable(log_dir)
    cfg = NodeConfig(swarm=swarm, robot=robot_id, scenario=_load_any_scenario(scenario),
                     listen=endpoint, connect=list(connect or []),
                     key=read_key(key) if key is not None else None,
                     zenoh_config=str(zenoh_config) if zenoh_config else None,
                     log_dir=str(log_dir) if log_dir else None, rate_hz=rate,
                     start_at=start_at, formation_steps=max_steps, join_after=join_after,
                     join_at=join_at, wait_timeout=wait_timeout,
                     startup_timeout=startup_timeout, halt_at=halt_at, join_due=tuple(due),
                     bare=bare, silence_s=silence, freeze_at=freeze_at,
                     hand_over=not gathered)
    node = RobotNode(cfg)
    watching = _robot_watching(cfg, live, record, ros2)
    if watching is not None:  # (closed before the robot's session is)
        node.on_open, node.on_close = watching.start, watching.close
    status = node.run()
    # Zenoh's callback threads must not keep a finished robot alive (they are not daemons):
    # leave now, with the robot's status
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def _check_times(rate, wait_timeout: float, startup_timeout, silence: float) -> None:
    """``robot``'s clocks, checked (one line each)."""
    if rate is not None and not rate > 0:
        raise InputError(f"--rate must be > 0, got {rate}")
    if not wait_timeout > 0:
        raise InputError(f"--wait-timeout must be > 0, got {wait_timeout}")
    if startup_timeout is not None and not startup_timeout > 0:
        raise InputError(f"--startup-timeout must be > 0, got {startup_timeout}")
    if not 0.5 <= silence < math.inf:
        raise InputError(f"--silence must be at least 0.5 s, got {silence:g}")


def _ros2_bridge(ros2: str | None, connect, wait: bool = False, only=None, session=None,
                 name: str = "polyform"):
    """``--ros2 NAMESPACE``: the bridge to the ROS 2 graph (``runtime.ros2``), on ``session``
    or a new Zenoh session connected to ``connect`` (rmw_zenoh's router by default), announced
    on stderr; or None."""
    if ros2 is None:
        return None
    from ..runtime.ros2 import Ros2Bridge, ready
    from ..runtime.transport import open_session

    ns = ready(ros2)
    own = session is None
    if own:
        session = open_session(None, list(connect or ["tcp/127.0.0.1:7447"]))
    bridge = Ros2Bridge(session, ns, name=name, wait=wait, only=only, own_session=own,
                        services=only is None)
    if only is None:
        print(f"ROS 2: {ns}/robot<i>/pose, {ns}/estimates; services {ns}/land"
              + (f" and {ns}/start (std_srvs/srv/Trigger); waiting for {ns}/start" if wait
                 else " (std_srvs/srv/Trigger)"), file=sys.stderr)
    return bridge


def _join_due(texts) -> list[tuple[int, int]]:
    """``--join-due INSTANT:ID`` (repeated) as ``(instant, id)`` pairs."""
    due = []
    for text in texts or []:
        at, _, rid = text.partition(":")
        try:
            due.append((int(at), int(rid)))
        except ValueError:
            raise InputError(f"--join-due must be INSTANT:ID, got '{text}'") from None
    return due


def _robot_watching(cfg, live: str | None, record: Path | None, ros2: str | None):
    """``robot --live/--record/--ros2``: the watch of the swarm on the robot's session (a
    robot's ROS 2 node publishes its own pose and the counts it hears), or None."""
    if live is None and record is None and ros2 is None:
        return None
    from ..runtime.watch import Watching

    _check_outputs(None, record)
    if ros2 is not None:  # (before the robot starts: one line if it cannot)
        from ..runtime.ros2 import ready

        ready(ros2)
    make = None if ros2 is None else (lambda bus: _ros2_bridge(
        ros2, None, only={cfg.robot}, session=bus.session, name=f"polyform_robot{cfg.robot}"))
    return Watching(cfg.scenario, cfg.swarm, cfg.key,
                    views=[_live_view(cfg.scenario, live, 0.0)], record=record, make=make)


@app.command()
def router(
    listen: Optional[list[str]] = typer.Option(None, "--listen", help="listen here "
                                               "(tcp/HOST:PORT, repeat; default "
                                               "tcp/127.0.0.1:7447)"),
    connect: Optional[list[str]] = typer.Option(None, "--connect", help="link to the router "
                                                "at this endpoint (repeat): robots of both "
                                                "find each other"),
    zenoh_config: Optional[Path] = typer.Option(None, help="Zenoh JSON5 configuration to "
                                                "start from (TLS certificates)"),
) -> None:
    """A Zenoh router: robots and ground stations that connect to it, on this host or others,
    exchange through it (`polyform robot --connect`, `polyform swarm --router`). Runs until
    Ctrl-C or SIGTERM."""
    import signal
    import threading

    from ..runtime.transport import open_router

    listen = list(listen or ["tcp/127.0.0.1:7447"])
    session = open_router(listen, list(connect or []), zenoh_config)
    done = threading.Event()
    before = signal.signal(signal.SIGTERM, lambda *_: done.set())
    linked = f", linked to {', '.join(connect)}" if connect else ""
    sys.stderr.write(f"router: listening on {', '.join(listen)}{linked} (Ctrl-C to stop)\n")
    sys.stderr.flush()
    try:
        while not done.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, before)
        session.close()
    sys.stderr.write("router: stopped\n")


@app.command()
def swarm(
    scenario: str = typer.Argument("triangle-7", help="TOML file or built-in name"),
    lockstep: bool = typer.Option(False, "--lockstep", help="each instant waits for both "
                                  "neighbours' messages (the default)"),
    rate: Optional[float] = typer.Option(None, help="run on the wall clock at this rate [Hz]"),
    kill: Optional[list[str]] = typer.Option(None, help="ROBOT@STEP: SIGKILL that robot's "
                                             "process at instant STEP (counted from the start, "
                                             "as --crash; after the phase switch)"),
    freeze: Optional[list[str]] = typer.Option(None, help="ROBOT@STEP[+SECONDS]: SIGSTOP "
                                               "that robot's process at instant STEP (and "
                                               "SIGCONT it SECONDS later)"),
    silence: float = typer.Option(2.0, help="the silence limit [s]: a robot silent that long "
                                  "(frozen) is taken as gone and repaired around"),
    join: Optional[list[str]] = typer.Option(None, help="AFTER@STEP: a new robot joins "
                                             "behind AFTER at instant STEP (from the start; "
                                             "after the phase switch)"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="formation steps"),
    key: Optional[Path] = typer.Option(None, help="shared key file for HMAC-SHA256"),
    zenoh_config: Optional[Path] = typer.Option(None, help="Zenoh JSON5 configuration"),
    transport: str = typer.Option("zenoh", help="what the robots talk over: "
                                  + TRANSPORTS.help()),
    timeout: float = typer.Option(600.0, help="end everything after this long [s]"),
    wait_timeout: float = typer.Option(10.0, help="a robot gives up after waiting this long "
                                       "for a neighbour [s]"),
    out: Optional[Path] = typer.Option(None, help="write the result files here"),
    record: Optional[Path] = RECORD,
    live: Optional[str] = typer.Option(None, help="serve the swarm to Foxglove while it runs, "
                                       "from what the robots publish, on PORT or HOST:PORT "
                                       "(host 127.0.0.1; the live extra)"),
    ros2: Optional[str] = ROS2,
    router: Optional[str] = typer.Option(None, help="the robots and the ground station are "
                                         "clients of this Zenoh router (tcp/HOST:PORT; alone:"
                                         " one started here) instead of a mesh of peers"),
    hosts: Optional[int] = typer.Option(None, "--hosts", help="run the robots on K simulated "
                                        "hosts (network namespaces on a bridge; root), a "
                                        "router on each, every message signed"),
    force: bool = typer.Option(False, help="run even if some chain is unstable"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Every robot its own process: launch the swarm over Zenoh on loopback (or every robot a
    thread, --transport loopback), play the ground station, kill and join robots when told,
    and gather the result."""
    from ..runtime.wire import read_key
    from ..sim.simulation import expected_steps
    from ..runtime.launcher import SwarmError, parse_fault, run_swarm

    if lockstep and rate is not None:
        raise InputError("give --lockstep or --rate HZ, not both")
    if rate is not None and not rate > 0:
        raise InputError(f"--rate must be > 0, got {rate}")
    if key is not None:
        read_key(key)
    _check_outputs(out, record)
    faults = ([parse_fault("kill", k) for k in kill or []]
              + [parse_fault("freeze", f) for f in freeze or []]
              + [parse_fault("join", j) for j in join or []])
    sc = _load_any_scenario(scenario)
    est_steps, form_steps = expected_steps(sc)
    view = _live_view(sc, live, 0.0)
    try:
        with _progress(not quiet, f"swarm {sc.name or scenario} (the anchor's instant)",
                       total=est_steps + (max_steps or form_steps), unit="instants") as prog:
            res = run_swarm(scenario, rate=rate, faults=faults, formation_steps=max_steps,
                            key_file=key, zenoh_config=zenoh_config, timeout=timeout,
                            wait_timeout=wait_timeout, force=force,
                            progress=prog if view is None else view.progress(prog),
                            transport=TRANSPORTS.canonical(transport), ros2=ros2,
                            router="" if router == "start" else router, hosts=hosts,
                            silence=silence)
    except SwarmError as e:
        sys.stderr.write(f"polyform: swarm failed: {_one_line(e)}\n")
        raise typer.Exit(1)
    finally:
        if view is not None:  # (the counts and faults went out as the robots reported them)
            view.finish()
            view.close()
    _swarm_output(res, scenario, out, record, json_out)


def _swarm_output(res, scenario, out, record, json_out: bool) -> None:
    """What ``swarm`` and ``ground`` write and print at the end."""
    summary = res.summary()
    written = res.save(out) if out is not None else []
    if record is not None:
        from ..viz.record import write_mcap

        written.append(write_mcap(res.result, record))
    if json_out:
        _emit_json(summary)
        return
    print_result(res, summary, scenario)
    if written:
        print(f"wrote {len(written)} files" + (f" to {out}" if out is not None else "")
              + (f" (recording {record})" if record is not None else ""))


@app.command()
def ground(
    scenario: str = typer.Argument(..., help="TOML file or built-in name (the robots' own)"),
    swarm_name: str = typer.Option(..., "--swarm", help="the swarm's name (its Zenoh keys)"),
    connect: Optional[list[str]] = typer.Option(None, help="the router the robots use "
                                                "(tcp/HOST:PORT, repeat): the ground "
                                                "station is its client"),
    listen: Optional[str] = typer.Option(None, help="listen here too (a peer, not a client)"),
    key: Optional[Path] = typer.Option(None, help="the swarm's shared key file (HMAC)"),
    zenoh_config: Optional[Path] = typer.Option(None, help="Zenoh JSON5 configuration"),
    rate: Optional[float] = typer.Option(None, help="the robots run on the wall clock at this "
                                         "rate [Hz] (as their --rate): announce instant 0"),
    timeout: float = typer.Option(600.0, help="give up after this long [s]"),
    out: Optional[Path] = typer.Option(None, help="write the result files here"),
    record: Optional[Path] = RECORD,
    force: bool = typer.Option(False, help="run even if some chain is unstable"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """The ground station alone, for robots started by hand on any hosts (`polyform robot
    --swarm NAME --id I --connect ENDPOINT`): the phase switch, and at the end every robot's
    record gathered over the bus into the result, JSON and files of `polyform swarm`."""
    from ..runtime.ground import run_ground
    from ..runtime.launcher import SwarmError
    from ..runtime.wire import read_key
    from ..sim.simulation import expected_steps

    if not connect and listen is None and zenoh_config is None:
        raise InputError("give --connect ENDPOINT (the router the robots use), --listen or "
                         "--zenoh-config")
    if key is not None:
        read_key(key)
    _check_outputs(out, record)
    sc = _load_any_scenario(scenario)
    try:
        with _progress(not quiet, f"ground station of {swarm_name} (the anchor's instant)",
                       total=sum(expected_steps(sc)), unit="instants") as prog:
            res = run_ground(scenario, swarm=swarm_name, connect=list(connect or []),
                             listen=listen, key_file=key, zenoh_config=zenoh_config,
                             rate=rate, timeout=timeout, force=force, progress=prog)
    except SwarmError as e:
        sys.stderr.write(f"polyform: swarm failed: {_one_line(e)}\n")
        raise typer.Exit(1)
    _swarm_output(res, scenario, out, record, json_out)


FLIGHT_FILTER = typer.Option(None, "--filter/--no-filter", help="each drone's safety filter "
                             "keeps the safety radius (default on)")
FLIGHT_SENSING = typer.Option(None, "--sensing-radius", help="the filter senses the drones "
                              "within this [m]")
FILTER_MARGIN = typer.Option(None, "--filter-margin", help="kept beyond the safety radius [m] "
                             "(default: the body's lag)")


def _report_flight(res, scenario, out, record, packets: bool, dry_run: bool,
                   json_out: bool) -> None:
    """What ``fly`` writes and prints once the drones have landed."""
    summary = res.summary()
    if packets and not json_out:
        _print_packets(res.body.stream())
    written = res.save(out) if out is not None else []
    if record is not None:
        from ..viz.record import write_mcap

        write_mcap(res, record)
    if json_out:
        _emit_json(summary)
        return
    print_result(res, summary, scenario)
    if dry_run:
        count = sum(1 for _ in res.body.stream())
        where = (f"written to {out / 'packets.csv'}" if written else
                 "--out DIR writes them to packets.csv, --packets prints them")
        print(f"dry run: {count} packets recorded ({where})")
    if written:
        print(f"wrote the run and the flight log to {out}")
    if record is not None:
        print(f"wrote the recording {record}")


@app.command()
def fly(
    scenario: str = typer.Argument("crazyflie-7", help="TOML file or built-in name"),
    body: Optional[str] = typer.Option(None, help="what carries the robots: "
                                       + FLIGHT_BODIES.help() + " (default kinematic)"),
    backend: Optional[str] = typer.Option(None, hidden=True, help="the former name of --body"),
    law: Optional[str] = typer.Option(None, help="formation law: " + FORMATION_LAWS.choices()),
    height: Optional[float] = typer.Option(None, help="flight height [m]"),
    max_speed: Optional[float] = typer.Option(None, "--max-speed",
                                              help="largest commanded speed allowed [m/s]"),
    arena: Optional[str] = typer.Option(None, help="X0,X1,Y0,Y1 [m]: no drone may leave it"),
    safety_radius: Optional[float] = typer.Option(None, "--safety-radius",
                                                  help="no two drones closer than this [m]"),
    safety_filter: Optional[bool] = FLIGHT_FILTER,
    sensing_radius: Optional[float] = FLIGHT_SENSING,
    filter_margin: Optional[float] = FILTER_MARGIN,
    uris: Optional[str] = typer.Option(None, help="comma-separated Crazyflie URIs, one per "
                                       "robot in ring order (cflib)"),
    strategy: Optional[str] = typer.Option(None, help="estimation strategy: "
                                           + STRATEGIES.choices()),
    setpoint_hz: Optional[float] = typer.Option(None, "--setpoint-hz",
                                                help="setpoints streamed per second"),
    mocap_noise: float = typer.Option(0.0, "--mocap-noise", help="std of the noise on every "
                                      "sensed position [m] (simulated bodies)"),
    seed: int = typer.Option(0, help="seed of the motion-capture noise"),
    dry_run: bool = typer.Option(False, "--dry-run", help="cflib: record every packet cflib "
                                 "would send, no radio (--out writes them to packets.csv)"),
    packets: bool = typer.Option(False, "--packets", help="with --dry-run: also print every "
                                 "packet on stdout, one line each, before the summary"),
    out: Optional[Path] = typer.Option(None, help="write the result files here"),
    record: Optional[Path] = RECORD,
    live: Optional[str] = LIVE,
    live_speed: float = LIVE_SPEED,
    ros2: Optional[str] = ROS2,
    ros2_connect: Optional[list[str]] = ROS2_CONNECT,
    wait_start: bool = typer.Option(False, "--wait-start", help="with --ros2: stay on the "
                                    "ground until NAMESPACE/start is called"),
    force: bool = typer.Option(False, help="fly even if the prediction breaks a limit or a "
                               "chain is unstable"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Fly a scenario: takeoff, estimation, formation, hover, landing, on simulated or real
    Crazyflies. Each drone's safety filter keeps the safety radius (--no-filter: off). The
    flight is first predicted with the kinematic body and refused (exit 2) when a drone would
    leave the arena, come closer than the safety radius or pass the speed limit; in flight, a
    breach of any of them lands every drone (exit 1)."""
    from ..runtime.body import BodyError
    from ..runtime.flight import fly as run_flight, law_for_flight
    from ..sim.simulation import expected_steps

    if packets and not dry_run:
        raise InputError("--packets goes with --dry-run (it prints the recorded packets)")
    _check_outputs(out, record)
    flight = {"height": height, "max_speed": max_speed, "arena": _parse_arena(arena),
              "safety_radius": safety_radius, "setpoint_hz": setpoint_hz,
              "safety_filter": safety_filter, "sensing_radius": sensing_radius,
              "filter_margin": filter_margin,
              "uris": [u.strip() for u in uris.split(",")] if uris is not None else None}
    backend = _flight_body(body, backend)
    sc = law_for_flight(_load_any_scenario(scenario).replace(
        estimation={"strategy": strategy and STRATEGIES.canonical(strategy)}), law)
    if wait_start and ros2 is None:
        raise InputError("--wait-start goes with --ros2 (it waits for NAMESPACE/start)")
    bridge = _ros2_bridge(ros2, ros2_connect, wait_start)
    views = [v for v in (_live_view(sc, live, live_speed, flight=True), bridge) if v]
    try:
        with _progress(not quiet, f"flying {sc.name or scenario} ({backend})",
                       total=sum(expected_steps(sc)) + 2, unit="instants") as prog:
            res = run_flight(sc, backend, force=force, dry_run=dry_run, mocap_noise=mocap_noise,
                             seed=seed, progress=Watched(prog, views) if views else prog,
                             **flight)
        for v in views:
            v.finish(res)
    except BodyError as e:
        sys.stderr.write(f"polyform: flight ended: {_one_line(e)}\n")
        raise typer.Exit(1)
    finally:
        for v in views:
            v.close()
    _report_flight(res, scenario, out, record, packets, dry_run, json_out)
