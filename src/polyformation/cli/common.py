"""What the commands share: the application, the options of perturbations, progress
displays, input checks and the scenario loader of the command line."""

from __future__ import annotations

import json
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from .._version import __version__
from ..errors import InputError
from ..model.registry import load_plugins, notice


from ..runtime.flight import BODIES as FLIGHT_BODIES  # noqa: E402

try:  # plugins register their variants before the options' choices and help are made
    load_plugins()
    _PLUGIN_ERROR = None
except InputError as _e:  # reported as one line when the command runs
    _PLUGIN_ERROR = _e


def _print_version(value: bool) -> None:
    if value:
        print(f"polyform {__version__}")
        raise typer.Exit(0)


app = typer.Typer(
    name="polyform",
    help="Self-organized polygon formation of robot swarms by distributed estimation.",
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _finite_positive(value: float, name: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a finite number > 0, got {value:g}")
    return value


def _emit_json(obj) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")


#: Seconds between two progress lines when stderr is not a terminal (a log, a pipe).
PROGRESS_EVERY_S = 5.0


def _duration(seconds: float) -> str:
    """``42 s``, ``3 min 5 s``, ``1 h 12 min``."""
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{int(seconds // 60)} min {int(seconds % 60)} s"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60)} min"


class _LineProgress:
    """Progress for a log or a pipe: one line on stderr every ``PROGRESS_EVERY_S`` seconds,
    with the count, the total, the time taken and the time left. ``at_most``: the total is a
    cap (the run may end sooner), so the time left is a bound; otherwise it is an estimate
    until the runner calls ``set_total`` with the exact one."""

    def __init__(self, label, total, completed, unit, at_most):
        self.label, self.total, self.done, self.unit = label, total, completed, unit
        self.at_most = at_most
        self.t0 = self.last = time.monotonic()
        # the rate counts from the first report (start-up, compiling, launching excluded)
        self.first: tuple | None = None

    def set_total(self, total: int) -> None:
        self.total, self.at_most = int(total), False

    def __call__(self, n) -> None:
        if self.first is None:
            self.first = (time.monotonic(), self.done)
        self.done += n
        if self.total is not None and self.done > self.total and not self.at_most:
            self.total = self.done  # the estimate was short
        now = time.monotonic()
        if now - self.last >= PROGRESS_EVERY_S:
            self.last = now
            sys.stderr.write(f"polyform: {self.line(now)}\n")
            sys.stderr.flush()

    def line(self, now) -> str:
        took = now - self.t0
        text = f"{self.label}: {self.done:,}"
        if self.total:
            text += f"/{'at most ' if self.at_most else ''}{self.total:,} {self.unit} " \
                    f"({min(100, 100 * self.done / self.total):.0f} %)"
        else:
            text += f" {self.unit}"
        text += f", {_duration(took)} so far"
        if self.total and self.first is not None and self.done > self.first[1]:
            rate = (self.done - self.first[1]) / max(now - self.first[0], 1e-9)
            left = max(self.total - self.done, 0) / rate
            text += f", {'at most ' if self.at_most else 'about '}{_duration(left)} left"
        return text


class _BarProgress:
    """Progress on a terminal: a rich bar with the time left (``set_total`` as above)."""

    def __init__(self, prog, task):
        self.prog, self.task = prog, task

    def set_total(self, total: int) -> None:
        self.prog.update(self.task, total=int(total))

    def __call__(self, n) -> None:
        self.prog.update(self.task, advance=n)


#: ``--record FILE.mcap``: the run, mission or flight as an MCAP file (``viz.record``).
RECORD = typer.Option(None, help="write the run as an MCAP file of Foxglove messages (the "
                      "live extra)")


#: ``--ros2 NAMESPACE``: ROS 2 topics and services in rmw_zenoh's format (``runtime.ros2``).
ROS2 = typer.Option(None, "--ros2", help="publish every robot's pose and the counts as ROS 2 "
                    "topics in rmw_zenoh's format under this namespace (--ros2 alone: "
                    "/polyform), and "
                    "serve its land (and a flight's start: --wait-start), std_srvs/srv/Trigger; "
                    "the ros2 extra")
ROS2_CONNECT = typer.Option(None, "--ros2-connect", help="with --ros2: the Zenoh router of "
                            "the ROS 2 graph (default tcp/127.0.0.1:7447, rmw_zenoh's)")


def _check_outputs(out, record) -> None:
    """Refuse, before any work, a result folder (``--out``) or a recording (``--record``)
    that cannot be written (one line)."""
    from ..io.files import check_writable

    if out is not None:
        check_writable(out)
    if record is not None:
        from ..viz.record import check_recording

        check_recording(record)


LIVE = typer.Option(None, help="serve the run to Foxglove while it runs, on PORT or HOST:PORT "
                    "(host 127.0.0.1; --live alone: 127.0.0.1:8765; the live extra)")
LIVE_SPEED = typer.Option(1.0, help="with --live: the run's pace, times real time (0: as fast "
                          "as it runs)")


def _live_view(sc, live: str | None, speed: float, flight: bool = False):
    """``--live``: the view serving the run (``viz.live``), announced on stderr, or None."""
    if live is None:
        return None
    from ..viz.live import LiveView, parse_endpoint

    host, port = parse_endpoint(live)
    view = LiveView(sc, host, port, speed, flight=flight)
    print(f"live view: ws://{host}:{view.port} (Foxglove or Lichtblick: open a connection, "
          "Foxglove WebSocket)", file=sys.stderr)
    return view


def _watched(view, prog, go):
    """``go(progress)``, with the live view watching (``view``, or None), closed after."""
    if view is None:
        return go(prog)
    try:
        result = go(view.progress(prog))
        view.finish(result)
        return result
    finally:
        view.close()


@contextmanager
def _progress(enabled: bool, label: str, total: int | None = None, completed: int = 0,
              unit: str = "steps", at_most: bool = False):
    """Progress on stderr, never on stdout (so ``--json`` output stays one object): a rich
    bar with the time left when stderr is a terminal, else one plain line every few seconds.
    ``None`` when disabled (``--quiet``). ``total`` may be a cap (``at_most``: the run can end
    sooner) or an estimate that the runner corrects (``set_total``). Yields the callback that
    advances it by a count."""
    if not enabled:
        yield None
        return
    if not sys.stderr.isatty():
        yield _LineProgress(label, total, completed, unit, at_most)
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    if total is None:
        columns = (SpinnerColumn(), TextColumn("{task.description}"),
                   TextColumn("{task.completed:,.0f} " + unit), TimeElapsedColumn())
    else:
        columns = (TextColumn("{task.description}"), BarColumn(),
                   TextColumn("{task.completed:,.0f}/" + ("at most " if at_most else "")
                              + "{task.total:,.0f} " + unit), TimeElapsedColumn(),
                   TextColumn("left" + (" at most" if at_most else "")),
                   TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True) as prog:
        yield _BarProgress(prog, prog.add_task(label, total=total, completed=completed))


# Perturbation flags, shared by ``run`` and ``estimate`` (each replaces the scenario's key).
NOISE_POSITION = typer.Option(None, "--noise-position", help="std of the noise on sensed "
                              "relative positions [m]")


NOISE_VELOCITY = typer.Option(None, "--noise-velocity", help="std of the noise on received "
                              "velocities [m/s]")


MAX_SPEED = typer.Option(None, "--max-speed", help="velocity saturation [m/s]")


DELAY = typer.Option(None, "--delay", help="communication delay [steps]")


LOSS = typer.Option(None, "--loss", help="probability that a message is lost")


CRASH = typer.Option(None, "--crash", help="ROBOT@STEP: the robot stops moving and answering "
                     "at that instant (repeat the option)")


PERTURBATION_SEED = typer.Option(None, "--perturbation-seed", help="seed of noise and losses")


SAFETY_RADIUS = typer.Option(None, "--safety-radius", help="every robot keeps this far from "
                            "the robots it senses (the safety filter; needs --max-speed) [m]")


SENSING_RADIUS = typer.Option(None, "--sensing-radius", help="the safety filter senses the "
                              "robots within this (default: the least it needs) [m]")


def _safety_changes(safety_radius, sensing_radius) -> dict:
    """The ``[safety]`` keys given on the command line."""
    out = {}
    for flag, key, value in (("--safety-radius", "radius", safety_radius),
                             ("--sensing-radius", "sensing_radius", sensing_radius)):
        if value is not None:
            if not (value > 0 and value < float("inf")):
                raise InputError(f"{flag} must be a finite number > 0, got {value}")
            out[key] = value
    return out


STALE_MESSAGES = typer.Option(None, "--stale-messages", help="reuse | alternate: what a robot "
                             "of a chain being counted does with a delayed or stale message")


def _perturbation_changes(noise_position, noise_velocity, max_speed, delay, loss, crash,
                          seed) -> dict:
    """The ``[perturbations]`` keys given on the command line, each checked with its flag's
    name."""
    from ..model.perturb import Crash, Perturbations

    out: dict = {}
    for flag, key, value in (("--noise-position", "noise_position", noise_position),
                             ("--noise-velocity", "noise_velocity", noise_velocity),
                             ("--max-speed", "max_speed", max_speed), ("--delay", "delay", delay),
                             ("--loss", "loss", loss), ("--perturbation-seed", "seed", seed)):
        if value is None:
            continue
        try:
            Perturbations(**{key: value})
        except InputError as e:
            raise InputError(f"{flag}: {e}") from None
        out[key] = value
    if crash:
        crashes = []
        for text in crash:
            robot, at, step = text.partition("@")
            try:
                crashes.append(Crash(int(robot), int(step)))
            except ValueError:
                raise InputError(f"--crash must be ROBOT@STEP with two integers >= 0, got "
                                 f"'{text}'") from None
        Perturbations(crashes=tuple(crashes))
        out["crashes"] = [{"robot": c.robot, "step": c.step} for c in crashes]
    return out


def _check_stale_messages(value):
    from ..sim.mission import STALE_MESSAGES

    if value is not None and value not in STALE_MESSAGES:
        raise InputError(f"--stale-messages must be one of {', '.join(STALE_MESSAGES)}, got "
                         f"'{value}'")
    return value


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", "-V", callback=_print_version,
                                 is_eager=True, help="print the version and exit"),
) -> None:
    """Self-organized polygon formation of robot swarms by distributed estimation."""


def _load_any_scenario(spec: str):
    """A scenario from a built-in name, a TOML file or a JSON file (what the launcher writes
    for a scenario made in Python)."""
    from ..io.scenario import load_scenario, scenario_from_dict

    if spec.endswith(".json") and Path(spec).is_file():
        try:
            data = json.loads(Path(spec).read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"{spec}: not a scenario JSON file ({e})") from None
        return scenario_from_dict(data, source=spec)
    return load_scenario(spec)


def _parse_arena(text: Optional[str]):
    if text is None:
        return None
    parts = text.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if len(vals) != 4:
        raise InputError(f"--arena must be X0,X1,Y0,Y1 in metres, got '{text}'")
    return vals


def _flight_body(body: Optional[str], former: Optional[str]) -> str:
    """``fly --body``, or its former name ``--backend`` (with a notice)."""
    if former is not None:
        if body is not None:
            raise InputError("give --body (--backend is its former name), not both")
        body = FLIGHT_BODIES.canonical(former)  # (a bad one: its one error line alone)
        notice("fly --backend is now called --body")
    return FLIGHT_BODIES.canonical(body or "kinematic")


def _load_or_run(source: str, quiet: bool):
    """A run folder written by ``run --out``, or a scenario to run now."""
    from ..sim.simulation import load_run, run_scenario

    p = Path(source)
    if p.is_dir():
        return load_run(p)
    from ..io.scenario import load_scenario
    from ..sim.simulation import expected_steps

    sc = load_scenario(source)
    with _progress(not quiet, f"running {source}", total=sum(expected_steps(sc)),
                   at_most=sc.is_mission) as prog:
        return run_scenario(source, progress=prog)


def _one_line(msg: str) -> str:
    """The message with every unprintable character (newlines included) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(msg))
