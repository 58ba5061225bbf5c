"""The ``polyform`` command line: ``estimate``, ``stability``, ``run``.

Human-readable output by default; ``--json`` prints exactly one JSON object on stdout. Every
error is one line on stderr and exit code 2 (130 on Ctrl-C).
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from . import defaults
from ._version import __version__
from .errors import InputError, PolyformError
from .io.scenario import builtin_names, scenario_with_options
from .interrupts import held_while_compiling
from .io.files import MADE_FOLDERS, check_writable, check_writable_file, remove_empty_made
from .model.analysis import PHASES, check_one_chain, stability_report
from .model.estimators import EVENT_LABELS, EVENT_STRATEGIES, STRATEGIES, strategy_sigma
from .model.formation_laws import FORMATION_LAWS
from .model.registry import load_plugins, notice
from .model.ring import Ring

from .runtime.flight import BODIES as FLIGHT_BODIES  # noqa: E402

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


def _check_strategy(strategy: str) -> str:
    return STRATEGIES.canonical(strategy)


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
STALE_MESSAGES = typer.Option(None, "--stale-messages", help="reuse | alternate: what a robot "
                             "of a chain being counted does with a delayed or stale message")


def _perturbation_changes(noise_position, noise_velocity, max_speed, delay, loss, crash,
                          seed) -> dict:
    """The ``[perturbations]`` keys given on the command line, each checked with its flag's
    name."""
    from .model.perturb import Crash, Perturbations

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
    from .sim.mission import STALE_MESSAGES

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


@app.command()
def estimate(
    robots: int = typer.Option(..., "--robots", "-n", help="the paper's n: robots 0..N-1 "
                               "(robot 0 fixed, N-1 move); the virtual robot N estimates N"),
    strategy: str = typer.Option(defaults.ESTIMATION_STRATEGY, help=STRATEGIES.help()),
    alpha: float = typer.Option(defaults.ESTIMATION_ALPHA, help="gain alpha"),
    dt: float = typer.Option(defaults.ESTIMATION_DT, help="sampling interval [s]"),
    seed: int = typer.Option(defaults.INITIAL_SEED, help="seed of the random initial positions"),
    spread: float = typer.Option(defaults.INITIAL_SPREAD, help="initial positions uniform in "
                                 "[-spread, spread]^2"),
    init: Optional[Path] = typer.Option(None, help="text file of N-1 lines 'x,y', one per "
                                        "moving robot"),
    max_steps: int = typer.Option(defaults.ESTIMATION_MAX_STEPS, help="step cap"),
    force: bool = typer.Option(False, help="run even if the dynamics are unstable"),
    noise_position: Optional[float] = NOISE_POSITION,
    noise_velocity: Optional[float] = NOISE_VELOCITY,
    max_speed: Optional[float] = MAX_SPEED,
    delay: Optional[int] = DELAY,
    loss: Optional[float] = LOSS,
    crash: Optional[list[str]] = CRASH,
    perturbation_seed: Optional[int] = PERTURBATION_SEED,
    stale_messages: Optional[str] = STALE_MESSAGES,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Estimate the size of one chain (paper, Section III), optionally under perturbations."""
    from .io.scenario import read_positions
    from .sim.engine import run_estimation

    _finite_positive(spread, "--spread")
    strategy = _check_strategy(strategy)
    rho = check_one_chain(robots, strategy, alpha, dt, max_steps=max_steps, force=force)
    sigma, delta = strategy_sigma(strategy), alpha * dt
    # Section III: robots 0..N-1 real (0 fixed at the origin), virtual robot N at the origin.
    ring = Ring.single_chain(robots)
    if init is not None:
        moving = read_positions(init, robots - 1)
    else:
        moving = np.random.default_rng(seed).uniform(-spread, spread, (robots - 1, 2))
    q0 = Ring.single_chain_positions(moving)
    changes = _perturbation_changes(noise_position, noise_velocity, max_speed, delay, loss,
                                    crash, perturbation_seed)
    _check_stale_messages(stale_messages)
    if changes or stale_messages is not None:
        _estimate_perturbed(ring, q0, robots, strategy, alpha, dt, max_steps, changes,
                            stale_messages or "reuse", rho, quiet, json_out)
        return
    with _progress(not quiet, f"estimating a chain of {robots}", total=max_steps,
                   at_most=True) as prog, \
            np.errstate(over="ignore", invalid="ignore"):
        est = run_estimation(ring, q0, strategy=strategy, alpha=alpha, dt=dt,
                             max_steps=max_steps, continue_for=1.0, record_every=None,
                             progress=prog)
    stopped = int(est.stopped_step[0])
    settled = int(est.settled_step([robots, 1])[0])
    final_ratio = float(est.ratio[-1, 0])
    value = float(est.value[est.steps, 0])
    last = float(est.value[-1, 0])
    result = _estimate_result(
        robots, strategy, declared=stopped >= 0,
        estimate=int(est.estimate[0]) if est.estimate[0] >= 1 else None, value=value,
        step=stopped, last=round(last) if math.isfinite(last) and last >= 0.5 else None,
        last_value=last)
    result.update({
        "settled_step": settled if settled >= 0 else None,
        "steps_simulated": est.horizon,
        "ratio": final_ratio if math.isfinite(final_ratio) and rho is not None else None,
        "spectral_radius": rho,
        "stable": rho is None or bool(rho < 1.0),
        "alpha": alpha,
        "dt": dt,
    })
    if rho is None:  # counted by events: where the robots are once counted
        result["final_offset_m"] = float(np.abs(est.q - q0).max())
    if json_out:
        _emit_json(result)
        return
    _print_estimate(result, est, sigma, delta, max_steps)


def _estimate_result(robots, strategy, *, declared, estimate, value, step, last,
                     last_value) -> dict:
    """The keys of ``estimate --json`` that say what was counted, named so that they cannot
    be misread: whether the vertex robot's stopping rule declared a count (``declared``), the
    count it declared and when (``declared_estimate``, ``declared_value``, ``declared_step``)
    and whether that is the chain's size (``declared_right``, null when nothing was
    declared); and the rounded estimate at the end of the run whether declared or not
    (``last_estimate``, ``last_estimate_value``, ``last_estimate_right``)."""
    def real(x):
        return float(x) if x is not None and math.isfinite(x) else None

    return {"robots": robots, "strategy": strategy, "declared": bool(declared),
            "declared_estimate": estimate if declared else None,
            "declared_value": real(value) if declared else None,
            "declared_step": int(step) if declared else None,
            "declared_right": (estimate == robots) if declared else None,
            "last_estimate": last, "last_estimate_value": real(last_value),
            "last_estimate_right": last == robots}


def _print_estimate(result, est, sigma, delta, max_steps) -> None:
    """The human-readable report of one chain's estimation."""
    robots, dt, rho = result["robots"], result["dt"], result["spectral_radius"]
    stopped = -1 if result["declared_step"] is None else result["declared_step"]
    settled = -1 if result["settled_step"] is None else result["settled_step"]
    value, final_ratio = result["declared_value"], float(est.ratio[-1, 0])
    if rho is None:
        print(f"chain of {robots} robots ({robots - 1} move), strategy {result['strategy']}: "
              f"{EVENT_LABELS[result['strategy']]}")
    else:
        print(f"chain of {robots} robots ({robots - 1} move), strategy {result['strategy']} "
              f"(sigma={sigma}), alpha*dt = {delta:g}")
    if result["declared"]:
        print(f"estimate: {result['declared_estimate']}  (declared final at step {stopped}, "
              f"t = {stopped * dt:.4g} s; real value {value:.6f})"
              + ("" if result["declared_right"] else f"  WRONG: the chain has {robots}"))
    elif result["last_estimate"] is None:
        print(f"estimate: none declared within {max_steps} steps, and the measured ratio "
              "never gave a finite estimate")
    else:
        print(f"estimate: none declared (the stopping rule never fired within {max_steps} "
              f"steps); the last value rounds to {result['last_estimate']} "
              f"({result['last_estimate_value']:.6f}, "
              + ("right)" if result["last_estimate_right"] else "wrong)"))
    if settled >= 0:
        print(f"rounded estimate equals {robots} from step {settled} (t = {settled * dt:.4g} s) "
              f"to the end of the {est.horizon}-step run")
    else:
        print(f"rounded estimate does not settle on {robots} within {est.horizon} steps")
    if rho is None:
        moved = result["final_offset_m"]
        print(f"every robot is back where it started (largest offset {moved:.3g} m)"
              if moved < 1e-9 else f"the robots end up to {moved:.3g} m from their starts")
        return
    print(f"final ratio |v_n'|/|v_n| = {final_ratio:.9g}; spectral radius {rho:.9f} "
          f"({'stable' if rho < 1 else 'UNSTABLE'})")


def _estimate_perturbed(ring, q0, robots, strategy, alpha, dt, max_steps, changes, lost,
                        rho, quiet, json_out) -> None:
    """``estimate`` under perturbations: the mission engine, estimation only."""
    from .io.scenario import EstimationConfig
    from .model.perturb import Perturbations
    from .sim.mission import run_mission

    for c in changes.get("crashes", []):
        if c["robot"] >= robots:
            raise InputError(f"--crash: robot {c['robot']} is not in the chain (0..{robots - 1})")
    pert = Perturbations(**{**changes, "crashes": tuple(changes.get("crashes", ()))})
    cfg = EstimationConfig(strategy=strategy, alpha=alpha, dt=dt, max_steps=max_steps,
                           stale_messages=lost)
    with _progress(not quiet, f"estimating a chain of {robots} (perturbed)",
                   total=max_steps, at_most=True) as prog, \
            np.errstate(over="ignore", invalid="ignore"):
        res = run_mission(ring, [[1.0, 0.0], [-1.0, 0.0]], q0, estimation=cfg,
                          perturbations=pert, progress=prog)
    mine = [e for e in res.estimates if e["chain"] == [0, robots]]
    e = mine[0] if mine else None
    stopped = None if e is None or e["forced"] else e["stopped"]
    estimate = None if e is None or e["estimate"] < 1 else e["estimate"]
    result = _estimate_result(robots, strategy, declared=stopped is not None,
                              estimate=estimate, value=None if e is None else e["value"],
                              step=stopped, last=estimate,
                              last_value=None if e is None else e["value"])
    result.update({
        "settled_step": None,
        "steps_simulated": res.steps,
        "spectral_radius": rho,
        "stable": rho is None or bool(rho < 1.0),
        "alpha": alpha,
        "dt": dt,
        "perturbations": pert.to_dict(),
        "stale_messages": lost,
    })
    if json_out:
        _emit_json(result)
        return
    print(f"chain of {robots} robots ({robots - 1} move), strategy {strategy}"
          + ("" if rho is None else f", alpha*dt = {alpha * dt:g}")
          + f"; perturbations: {pert.describe()}"
          + (f"; stale messages: {lost}" if pert.loss or pert.delay else ""))
    if stopped is None:
        print(f"estimate: none declared (the stopping rule never fired within {max_steps} "
              "steps)" + ("" if estimate is None else f"; the last value rounds to {estimate} "
                          + ("(right)" if estimate == robots else "(wrong)")))
    else:
        print(f"estimate: {estimate} (declared final at step {stopped}, t = {stopped * dt:.4g} "
              f"s; real value {e['value']:.6f})"
              + ("" if estimate == robots else f"  WRONG: the chain has {robots}"))


@app.command()
def stability(
    robots: int = typer.Option(..., "--robots", "-n", help="estimation: the paper's n "
                               "(n' = N-1 move); formation: robots in the chain incl. its vertex"),
    alpha: float = typer.Option(..., help="gain alpha"),
    dt: float = typer.Option(..., help="sampling interval [s]"),
    strategy: str = typer.Option(defaults.ESTIMATION_STRATEGY, help="sets sigma: latest -> 1, "
                                 "two-instant(-as-printed) -> 2"),
    sigma: Optional[int] = typer.Option(None, help="1 or 2; overrides the strategy's sigma"),
    phase: str = typer.Option("estimation", help="estimation | formation"),
    tolerance: float = typer.Option(defaults.FORMATION_TOLERANCE, help="formation tolerance "
                                    "used for the predicted steps"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Exact stability of one chain, beside the paper's sufficient bound."""
    _check_strategy(strategy)
    if phase not in PHASES:
        raise InputError(f"unknown phase '{phase}' (choose from {', '.join(PHASES)})")
    _finite_positive(alpha, "--alpha")
    _finite_positive(dt, "--dt")
    _finite_positive(tolerance, "--tolerance")
    if sigma is None:
        sigma = strategy_sigma(strategy)
    if sigma not in (1, 2):
        raise InputError(f"--sigma must be 1 or 2, got {sigma}")
    min_robots = 2 if phase == "estimation" else 1
    if robots < min_robots:
        raise InputError(f"--robots must be >= {min_robots} for the {phase} phase, got {robots}")
    rep = stability_report(phase, robots, alpha, dt, sigma, tolerance=tolerance)
    d = rep.to_dict()
    if json_out:
        _emit_json(d)
        return
    what = (f"estimation chain of {robots} robots ({robots - 1} move)" if phase == "estimation"
            else f"formation chain of {robots} robots (vertex robot last)")
    print(f"{what}, sigma = {sigma}, alpha*dt = {rep.delta:g}")
    print(f"  spectral radius      {rep.spectral_radius:.12f}  "
          f"({'stable' if rep.stable else 'UNSTABLE'})")
    print(f"  stable exactly for   0 < alpha*dt < {rep.max_stable_delta:.6g}")
    thm = "Theorem 1" if sigma == 1 else "Theorem 3"
    print(f"  paper's bound        alpha*dt < {rep.paper_bound:.6g} ({thm}, sufficient only): "
          f"{'holds' if rep.paper_bound_holds else 'does not hold'}")
    print(f"  fastest alpha*dt     {rep.best_delta:.6g} (spectral radius "
          f"{rep.best_spectral_radius:.9f})")
    if rep.predicted_steps is None:
        print("  predicted steps      none: unstable")
    else:
        print(f"  predicted steps      {rep.predicted_steps} (t = {rep.predicted_steps * dt:.4g} s)")


def _print_mission(result, summary) -> None:
    """The human-readable report of a mission run."""
    if not summary["stable"]:
        print("warning: unstable parameters (forced); see `polyform stability`", file=sys.stderr)
    print(f"{summary['scenario'] or 'mission'}: {summary['initial_robots']} robots, vertex "
          f"robots {summary['initial_vertices']}; perturbations: "
          f"{result.perturbations.describe()}")
    start = summary["formation_start"]
    if "switch_instant" in summary:  # a swarm: the paper's phases, then a mission
        print(f"estimation phase: {summary['switch_instant']} steps, then the switch "
              "(instants count from the start)")
    else:
        print("first estimates complete at step " + ("-" if start is None else
                                                      f"{start} (t = {start * result.dt:.4g} s)"))
    for ev in summary["events"]:
        extra = f", {ev['heir']} takes over its role" if "heir" in ev else ""
        extra += f", new robot id {ev['id']}" if "id" in ev else ""
        print(f"  event at instant {ev['instant']} (t = {ev['time']:.4g} s): "
              f"{ev['what']}{extra}")
    print(f"{'chain':>10} {'robots':>6} {'estimate':>8} {'started':>8} {'stopped':>8}  trigger")
    for e in summary["estimates"]:
        flag = "  WRONG" if e["estimate"] != e["robots"] else ""
        flag += "  (step cap)" if e["forced"] else ""
        print(f"{e['chain'][0]:>4} ->{e['chain'][1]:>4} {e['robots']:>6} {e['estimate']:>8} "
              f"{e['started']:>8} {e['stopped']:>8}  {e['trigger']}{flag}")
    for r in summary["recovery"]:
        back = ("not back within tolerance" if r["recovered_instant"] is None else
                f"back within tolerance after {r['recovery_time']:.4g} s")
        print(f"  after {r['event']}: {back}")
    conv = summary["converged_instant"]
    print("formation: " + ("not within tolerance at the end" if conv is None else
                            f"within tolerance {summary['tolerance']:g} from step {conv} "
                            f"(t = {conv * result.dt:.4g} s) to the end")
          + f"; final vertex error {summary['final_vertex_error']:.3g} m")


@app.command()
def run(
    scenario: Optional[str] = typer.Argument(None, help="TOML file or built-in name: "
                                             + builtin_names()),
    shape: Optional[str] = typer.Option(None, help="regular:K, star:K or star:K:RATIO "
                                        "(replaces the scenario's polygon)"),
    radius: Optional[float] = typer.Option(None, help="circumradius for --shape [m]"),
    polygon: Optional[Path] = typer.Option(None, help="CSV or JSON file of vertex coordinates"),
    robots: Optional[int] = typer.Option(None, "--robots", "-n", help="number of robots "
                                         "(vertices then placed automatically)"),
    vertices: Optional[str] = typer.Option(None, help="'auto' or a list like 0,5,9"),
    skip_estimation: bool = typer.Option(False, help="give the vertex robots the true counts"),
    out: Optional[Path] = typer.Option(None, help="write summary.json, trajectories and PNG "
                                       "figures here"),
    force: bool = typer.Option(False, help="run even if some chain is unstable"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="formation steps "
                                            "(a mission then runs them all instead of ending "
                                            "once formed after its last event)"),
    noise_position: Optional[float] = NOISE_POSITION,
    noise_velocity: Optional[float] = NOISE_VELOCITY,
    max_speed: Optional[float] = MAX_SPEED,
    delay: Optional[int] = DELAY,
    loss: Optional[float] = LOSS,
    crash: Optional[list[str]] = CRASH,
    perturbation_seed: Optional[int] = PERTURBATION_SEED,
    stale_messages: Optional[str] = STALE_MESSAGES,
    law: Optional[str] = typer.Option(None, help="formation law (a new law gets its own "
                                      "gains): " + FORMATION_LAWS.help()),
    strategy: Optional[str] = typer.Option(None, help="estimation strategy (replaces the "
                                           "scenario's): " + STRATEGIES.help()),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Run a scenario: estimation on every chain, then the formation (with perturbations or
    [[events]]: a mission, every chain on its own)."""
    from .sim.simulation import expected_steps, run_scenario

    changes = _perturbation_changes(noise_position, noise_velocity, max_speed, delay, loss,
                                    crash, perturbation_seed)
    _check_stale_messages(stale_messages)
    if law is not None:
        law = FORMATION_LAWS.canonical(law)
    sc = scenario_with_options(scenario, shape, radius, polygon, robots, vertices,
                               changes, stale_messages, max_steps, law, strategy)
    if out is not None:
        check_writable(out)
    with _progress(not quiet, f"running {sc.name or scenario}",
                   total=sum(expected_steps(sc, skip_estimation)),
                   at_most=sc.is_mission) as prog:
        result = run_scenario(sc, skip_estimation=skip_estimation, force=force, progress=prog,
                              stop_when_formed=max_steps is None)
    summary = result.summary()
    written = []
    if out is not None:
        written = result.save(out)
    if json_out:
        _emit_json(summary)
        return
    if summary.get("mission"):
        _print_mission(result, summary)
        if written:
            print(f"wrote {len(written)} files to {out}")
        return
    _print_run(result, summary, scenario)
    if written:
        print(f"wrote {len(written)} files to {out}")


def _print_run(result, summary, scenario) -> None:
    """The human-readable report of a plain run."""
    if not summary["stable"]:
        print("warning: unstable parameters (forced); see `polyform stability`", file=sys.stderr)
    est = result.estimation
    print(f"{summary['scenario'] or scenario}: {summary['robots']} robots, "
          f"{len(summary['vertices'])} vertex robots {summary['vertices']}")
    print(f"{'chain':>5} {'from':>5} {'to':>5} {'robots':>6} {'estimate':>8} {'stopped':>8}")
    for i, c in enumerate(summary["chains"]):
        e = "-" if c["estimate"] is None else str(c["estimate"])
        s = "-" if c["stopped_step"] is None else str(c["stopped_step"])
        flag = "" if c["estimate"] in (None, c["robots"]) else "  WRONG"
        print(f"{i:>5} {c['from']:>5} {c['to']:>5} {c['robots']:>6} {e:>8} {s:>8}{flag}")
    if est is not None:
        print(f"estimation: {summary['estimation_steps']} steps "
              f"({result.estimation_time:.4g} s, {est.strategy}"
              + (")" if est.strategy in EVENT_STRATEGIES else f", alpha*dt = {est.delta:g})")
              + ("" if est.complete else "; some vertex robots never stopped"))
    f = result.formation
    conv = summary["formation_converged_step"]
    if conv is None:
        print(f"formation: not within tolerance {f.tolerance:g} after {f.steps} steps "
              f"({f.steps * f.dt:.4g} s)")
    else:
        print(f"formation: within tolerance {f.tolerance:g} from step {conv} "
              f"(t = {conv * f.dt:.4g} s into the formation, {f.law_text()})")
    print(f"final vertex error {summary['final_vertex_error']:.3g} m, "
          f"final max speed {summary['final_max_speed']:.3g} m/s")


def _load_any_scenario(spec: str):
    """A scenario from a built-in name, a TOML file or a JSON file (what the launcher writes
    for a scenario made in Python)."""
    from .io.scenario import load_scenario, scenario_from_dict

    if spec.endswith(".json") and Path(spec).is_file():
        try:
            data = json.loads(Path(spec).read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"{spec}: not a scenario JSON file ({e})") from None
        return scenario_from_dict(data, source=spec)
    return load_scenario(spec)


@app.command()
def robot(
    scenario: str = typer.Argument(..., help="TOML file or built-in name (every robot of a "
                                   "swarm runs the same)"),
    swarm: str = typer.Option(..., "--swarm", help="the swarm's name (its Zenoh keys)"),
    robot_id: int = typer.Option(..., "--id", help="this robot's id in the ring"),
    endpoint: Optional[str] = typer.Option(None, help="listen here, e.g. tcp/127.0.0.1:7447"),
    connect: Optional[list[str]] = typer.Option(None, help="connect to this endpoint "
                                                "(repeat)"),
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
) -> None:
    """One robot: the robot program in its own process, talking to its two ring neighbours over
    Zenoh (normally started by `polyform swarm`)."""
    from .runtime.node import NodeConfig, RobotNode, die_with_parent
    from .runtime.wire import read_key

    die_with_parent()
    if rate is not None and not rate > 0:
        raise InputError(f"--rate must be > 0, got {rate}")
    if not wait_timeout > 0:
        raise InputError(f"--wait-timeout must be > 0, got {wait_timeout}")
    if startup_timeout is not None and not startup_timeout > 0:
        raise InputError(f"--startup-timeout must be > 0, got {startup_timeout}")
    due = []
    for text in join_due or []:
        at, _, rid = text.partition(":")
        try:
            due.append((int(at), int(rid)))
        except ValueError:
            raise InputError(f"--join-due must be INSTANT:ID, got '{text}'") from None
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
                     bare=bare)
    status = RobotNode(cfg).run()
    # Zenoh's callback threads must not keep a finished robot alive (they are not daemons):
    # leave now, with the robot's status
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


@app.command()
def swarm(
    scenario: str = typer.Argument("triangle-7", help="TOML file or built-in name"),
    lockstep: bool = typer.Option(False, "--lockstep", help="each instant waits for both "
                                  "neighbours' messages (the default)"),
    rate: Optional[float] = typer.Option(None, help="run on the wall clock at this rate [Hz]"),
    kill: Optional[list[str]] = typer.Option(None, help="ROBOT@STEP: SIGKILL that robot's "
                                             "process at instant STEP (counted from the start, "
                                             "as --crash; after the phase switch)"),
    join: Optional[list[str]] = typer.Option(None, help="AFTER@STEP: a new robot joins "
                                             "behind AFTER at instant STEP (from the start; "
                                             "after the phase switch)"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="formation steps"),
    key: Optional[Path] = typer.Option(None, help="shared key file for HMAC-SHA256"),
    zenoh_config: Optional[Path] = typer.Option(None, help="Zenoh JSON5 configuration"),
    timeout: float = typer.Option(600.0, help="end everything after this long [s]"),
    wait_timeout: float = typer.Option(10.0, help="a robot gives up after waiting this long "
                                       "for a neighbour [s]"),
    out: Optional[Path] = typer.Option(None, help="write the result files here"),
    force: bool = typer.Option(False, help="run even if some chain is unstable"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Every robot its own process: launch the swarm over Zenoh on loopback, play the ground
    station, kill and join robots when told, and gather the result."""
    from .runtime.wire import read_key
    from .sim.simulation import expected_steps
    from .runtime.launcher import SwarmError, parse_fault, run_swarm

    if lockstep and rate is not None:
        raise InputError("give --lockstep or --rate HZ, not both")
    if rate is not None and not rate > 0:
        raise InputError(f"--rate must be > 0, got {rate}")
    if key is not None:
        read_key(key)
    if out is not None:
        check_writable(out)
    faults = ([parse_fault("kill", k) for k in kill or []]
              + [parse_fault("join", j) for j in join or []])
    sc = _load_any_scenario(scenario)
    est_steps, form_steps = expected_steps(sc)
    try:
        with _progress(not quiet, f"swarm {sc.name or scenario} (the anchor's instant)",
                       total=est_steps + (max_steps or form_steps), unit="instants") as prog:
            res = run_swarm(scenario, rate=rate, faults=faults, formation_steps=max_steps,
                            key_file=key, zenoh_config=zenoh_config, timeout=timeout,
                            wait_timeout=wait_timeout, force=force, progress=prog)
    except SwarmError as e:
        sys.stderr.write(f"polyform: swarm failed: {_one_line(e)}\n")
        raise typer.Exit(1)
    summary = res.summary()
    written = res.save(out) if out is not None else []
    if json_out:
        _emit_json(summary)
        return
    if summary.get("mission"):
        _print_mission(res.result, summary)
    else:
        _print_run(res.result, summary, scenario)
    _print_swarm(summary)
    if written:
        print(f"wrote {len(written)} files to {out}")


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


def _print_packets(stream) -> None:
    """``fly --dry-run --packets``: every recorded packet, one line each."""
    for r in stream:
        line = f"{r['t']:9.3f} s  drone {r['drone']}  {r['uri']}  {r['kind']}"
        if r["kind"] == "full_state":
            x, y, z = r["pos"]
            vx, vy, vz = r["vel"]
            line += f"  pos ({x:.3f}, {y:.3f}, {z:.3f})  vel ({vx:.3f}, {vy:.3f}, {vz:.3f})"
        print(line)


def _flight_body(body: Optional[str], former: Optional[str]) -> str:
    """``fly --body``, or its former name ``--backend`` (with a notice)."""
    if former is not None:
        if body is not None:
            raise InputError("give --body (--backend is its former name), not both")
        notice("fly --backend is now called --body")
        body = former
    return FLIGHT_BODIES.canonical(body or "kinematic")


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
    force: bool = typer.Option(False, help="fly even if the prediction breaks a limit or a "
                               "chain is unstable"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Fly a scenario: takeoff, estimation, formation, hover, landing, on simulated or real
    Crazyflies. The flight is first predicted with the kinematic body and refused (exit 2)
    when a drone would leave the arena, come closer than the safety radius or pass the speed
    limit."""
    from .runtime.body import BodyError
    from .runtime.flight import fly as run_flight
    from .sim.simulation import expected_steps

    if packets and not dry_run:
        raise InputError("--packets goes with --dry-run (it prints the recorded packets)")
    if out is not None:
        check_writable(out)
    flight = {"height": height, "max_speed": max_speed, "arena": _parse_arena(arena),
              "safety_radius": safety_radius, "setpoint_hz": setpoint_hz,
              "uris": [u.strip() for u in uris.split(",")] if uris is not None else None}
    backend = _flight_body(body, backend)
    sc = _load_any_scenario(scenario).replace(
        estimation={"strategy": strategy and _check_strategy(strategy)},
        formation={"law": law and FORMATION_LAWS.canonical(law)})
    try:
        with _progress(not quiet, f"flying {sc.name or scenario} ({backend})",
                       total=sum(expected_steps(sc)) + 2, unit="instants") as prog:
            res = run_flight(sc, backend, force=force, dry_run=dry_run, mocap_noise=mocap_noise,
                             seed=seed, progress=prog, **flight)
    except BodyError as e:
        sys.stderr.write(f"polyform: flight ended: {_one_line(e)}\n")
        raise typer.Exit(1)
    summary = res.summary()
    if packets and not json_out:
        _print_packets(res.body.stream())
    written = res.save(out) if out is not None else []
    if json_out:
        _emit_json(summary)
        return
    _print_run(res.run, res.run.summary(), scenario)
    _print_flight(summary)
    if dry_run:
        count = sum(1 for _ in res.body.stream())
        where = (f"written to {out / 'packets.csv'}" if written else
                 "--out DIR writes them to packets.csv, --packets prints them")
        print(f"dry run: {count} packets recorded ({where})")
    if written:
        print(f"wrote the run and the flight log to {out}")


def _print_flight(s: dict) -> None:
    what = f"{s['backend']}" + (" (dry run: no radio)" if s["dry_run"] else "")
    print(f"flight on {what}: {s['drones']} drones at {s['height_m']:g} m, "
          f"{s['flight_time_s']:.1f} s in all (estimation {s['estimation_time_s']:.1f} s, "
          f"formation {s['formation_time_s']:.1f} s), {s['setpoints']} setpoints at "
          f"{s['setpoint_hz']:g} Hz")
    print(f"flown: final vertex error {s['final_vertex_error'] * 100:.2f} cm, "
          f"min separation {s['min_separation_m']:.2f} m, top speed "
          f"{s['max_speed_m_s']:.2f} m/s (commanded {s['max_commanded_speed_m_s']:.2f}), "
          f"tracking error up to {s['max_tracking_error_m'] * 100:.1f} cm horizontally and "
          f"{s['max_height_error_m'] * 100:.1f} cm in height")


def _print_swarm(s: dict) -> None:
    t = s["transport"]
    drops = sum(s["messages_dropped"].values())
    print(f"swarm: {s['processes']} processes over Zenoh ({t['mode']}, {t['endpoints']}, "
          f"{t['time']}{', HMAC' if t['hmac'] else ''}): {s['rounds_per_s']:.0f} rounds/s, "
          f"{s['messages_sent']} messages sent, {s['messages_received']} received, "
          f"{drops} dropped" + (f" {s['messages_dropped']}" if drops else "")
          + (f", latency {s['latency_mean_ms']:.2f} ms mean" if s["latency_mean_ms"] else ""))
    for ev in s["events"]:
        det = ev.get("detected_after_ms")
        line = f"  {ev['what']} at instant {ev['instant']}"
        if "detected_by" in ev:
            line += f": detected by robots {ev['detected_by']}"
            if det:
                line += f" after {max(det):.1f} ms"
        rec = ev.get("recovered_instant")
        line += ("; formation back within tolerance at instant "
                 f"{rec}" if rec is not None else "; formation not back within tolerance")
        print(line)


@app.command()
def reproduce(
    out: Path = typer.Option(Path("reproduction"), help="folder for report.md, report.html, "
                             "claims.json and the figures"),
    quick: bool = typer.Option(False, help="smaller grids and fewer runs (about 30 s)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    json_out: bool = typer.Option(False, "--json", help="print claims.json's object"),
) -> None:
    """Regenerate Section V of the paper and check every claim: report.md, report.html,
    claims.json."""
    from .studies.reproduce import build_report, work_units, write_reproduction

    check_writable(out)
    with _progress(not quiet, "reproducing Section V", total=work_units(quick),
                   unit="parts") as prog:
        rep = build_report(quick=quick, progress=prog)
    write_reproduction(rep, out)
    if json_out:
        _emit_json(rep.claims_json())
        return
    verdicts = [c.verdict for c in rep.claims]
    print(f"{len(rep.claims)} claims checked: {verdicts.count('agree')} agree, "
          f"{verdicts.count('partly')} partly, {verdicts.count('differ')} differ "
          f"({rep.facts['elapsed_s']:.0f} s)")
    for c in rep.claims:
        print(f"  {c.verdict:<7} {c.source}: {c.claim}")
    print(f"wrote {out / 'report.md'}, {out / 'report.html'}, {out / 'claims.json'} and "
          f"{len(rep.figures)} figures")


@app.command()
def robustness(
    out: Path = typer.Option(Path("robustness"), help="folder for robustness.md, .html, "
                             ".json and the figures"),
    runs: int = typer.Option(200, help="Monte Carlo runs per point"),
    quick: bool = typer.Option(False, help="small grids and a 7-robot join/leave (about a "
                               "minute with --runs 20)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    json_out: bool = typer.Option(False, "--json", help="print the tolerated limits as JSON"),
) -> None:
    """Measure what holds under noise, loss, delay, leaving and joining: Monte Carlo report."""
    from .studies.robustness import (TOLERANCE_HEADERS, build_study, tolerance_rows,
                                     work_units, write_robustness)
    from .viz.report import text_table

    if not 1 <= runs <= 100_000:
        raise InputError(f"--runs must be in 1..100000, got {runs}")
    check_writable(out)
    with _progress(not quiet, "robustness study", total=work_units(quick),
                   unit="points") as prog:
        study = build_study(quick=quick, runs=runs, progress=prog)
    written = write_robustness(study, out)
    if json_out:
        _emit_json({"tolerates": study["tolerates"], "runs": runs,
                    "recovery": study["join_leave"].recovery()})
        return
    if study["tolerates"]:
        print(text_table(TOLERANCE_HEADERS, tolerance_rows(study["tolerates"])))
    recovery = study["join_leave"].recovery()
    if recovery:
        print()
        print(text_table([f"{study['join_leave'].name}: event", "recovered after [s]"],
                         [[r["event"], "never" if r["recovery_time"] is None
                           else round(r["recovery_time"], 1)] for r in recovery]))
    print(f"wrote {len(written)} files to {out} ({study['elapsed_s']:.0f} s)")


@app.command()
def compare(
    scenario: str = typer.Argument("hexagon-120", help="TOML file or built-in name"),
    max_speed: float = typer.Option(1.0, "--max-speed", help="speed limit for every law [m/s]"),
    skip_estimation: bool = typer.Option(False, help="give the vertex robots the true counts"),
    out: Optional[Path] = typer.Option(None, help="write compare.json, compare.md and "
                                       "compare.png here"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Formation laws side by side: displacement-based consensus (the textbook baseline), the
    paper's law and the fast law, under one speed limit."""
    from .studies.compare import compare as run_compare
    from .studies.compare import public, write_compare

    if out is not None:
        check_writable(out)
    from .studies.compare import LAWS

    with _progress(not quiet, "comparing the formation laws", total=len(LAWS),
                   unit="laws") as prog:
        res = run_compare(_load_any_scenario(scenario), max_speed=max_speed,
                          skip_estimation=skip_estimation, progress=prog)
    written = write_compare(res, out) if out is not None else []
    if json_out:
        _emit_json(public(res))
        return
    b = res["bound_time_s"]
    print(f"{res['scenario']}: {res['robots']} robots, speed limit {max_speed:g} m/s, "
          f"travel-time bound {b:.1f} s")
    print(f"{'law':>10} {'local':>6} {'steps':>7} {'time s':>8} {'x bound':>8} "
          f"{'excursion m':>12} {'final error':>12}")
    for r in res["rows"]:
        t = r["converged_time_s"]
        print(f"{r['law']:>10} {'yes' if r['local'] else 'no':>6} "
              f"{'-' if t is None else r['converged_step']:>7} "
              f"{'-' if t is None else f'{t:.1f}':>8} {'-' if t is None else f'{t / b:.2f}':>8} "
              f"{r['peak_excursion_m']:>12.2f} {r['final_vertex_error']:>12.2e}")
    if written:
        print(f"wrote {len(written)} files to {out}")


def _load_or_run(source: str, quiet: bool):
    """A run folder written by ``run --out``, or a scenario to run now."""
    from .sim.simulation import load_run, run_scenario

    p = Path(source)
    if p.is_dir():
        return load_run(p)
    from .io.scenario import load_scenario
    from .sim.simulation import expected_steps

    sc = load_scenario(source)
    with _progress(not quiet, f"running {source}", total=sum(expected_steps(sc)),
                   at_most=sc.is_mission) as prog:
        return run_scenario(source, progress=prog)


@app.command()
def animate(
    source: str = typer.Argument(..., help="run folder (from run --out) or scenario"),
    out: Path = typer.Option(..., help="FILE.gif or FILE.mp4"),
    fps: int = typer.Option(15, help="frames per second"),
    duration: float = typer.Option(10.0, help="length of the animation [s]; frames are "
                                   "sampled evenly in time"),
    size: int = typer.Option(520, help="frame width and height [px]"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
) -> None:
    """Animate a run: ring edges, vertex robots, target outline, time and phase."""
    from .viz.animate import write_animation

    if not 100 <= size <= 2000:
        raise InputError(f"--size must be in 100..2000, got {size}")
    check_writable_file(out)
    result = _load_or_run(source, quiet)
    frames = max(2, round(fps * duration))
    with _progress(not quiet, f"rendering {out.name}", total=frames, unit="frames") as prog:
        path = write_animation(result, out, fps=fps, duration=duration, size_px=size,
                               progress=prog)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {frames} frames)")


@app.command()
def view(
    source: str = typer.Argument(..., help="run folder (from run --out) or scenario"),
    out: Optional[Path] = typer.Option(None, help="HTML file (default: RUN_DIR/view.html)"),
    max_frames: int = typer.Option(600, help="frames kept, evenly in time"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
) -> None:
    """Write one self-contained HTML page that plays a run (no network needed)."""
    from .io.files import atomic_write_bytes
    from .viz.view import viewer_html

    if max_frames < 2:
        raise InputError(f"--max-frames must be >= 2, got {max_frames}")
    if out is not None:
        check_writable_file(out)
    result = _load_or_run(source, quiet)
    if out is None:
        out = (Path(source) if Path(source).is_dir() else Path(".")) / "view.html"
    path = atomic_write_bytes(out, viewer_html(result, max_frames).encode())
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB); open it in a browser")


def speed_ratio(ratio: float) -> str:
    """A speed ratio that reads at any size: ``12.5x``, ``0.25x``, or ``1/2300`` for one far
    below 1 (three significant digits at most).

    Examples
    --------
    >>> speed_ratio(12.49), speed_ratio(0.25), speed_ratio(1 / 2312.7), speed_ratio(0.0)
    ('12.49x', '0.25x', '1/2,310', '0x')
    """
    if ratio >= 0.1 or ratio <= 0:
        return f"{ratio:.2f}x" if ratio > 0 else "0x"
    inverse = float(f"{1 / ratio:.3g}")
    return f"1/{inverse:,.0f}" if inverse >= 100 else f"1/{inverse:g}"


def bench_table(rows) -> str:
    """Human-readable benchmark table with the ratios measured in the same run."""
    lines = [f"{'phase':<10} {'sigma':>5} {'robots':>9} {'batch':>5} {'engine':<13} "
             f"{'robot-steps/s':>14} {'vs numpy':>9} {'peak mem':>10} {'peak/state':>10}"]
    def key_of(r):
        return (r["phase"], r["sigma"], r["robots"], r["batch"], r.get("law"), r.get("strategy"))

    base = {key_of(r): r["robot_steps_per_s"] for r in rows
            if r["engine"] in ("numpy", "mission-numpy")}
    mission = any(r["engine"].startswith("mission-") for r in rows)
    if mission:
        lines[0] = f"{'what':<32} " + lines[0]
    for r in rows:
        key = key_of(r)
        ratio = (f"{speed_ratio(r['robot_steps_per_s'] / base[key]):>9}" if key in base
                 else f"{'-':>9}")  # no NumPy row to compare with
        what = (f"{r.get('law')} law" if r["phase"] == "formation" else r.get("strategy"))
        lines.append((f"{what:<32} " if mission else "") +
                     f"{r['phase']:<10} {r['sigma']:>5} {r['robots']:>9,} {r['batch']:>5} "
                     f"{r['engine']:<13} {r['robot_steps_per_s']:>14.3g} {ratio} "
                     f"{r['peak_mem_bytes'] / 1e6:>8.1f}MB "
                     f"{r['peak_mem_bytes'] / r['state_bytes']:>10.2f}")
    return "\n".join(lines)


@app.command()
def bench(
    robots: Optional[list[int]] = typer.Option(None, "--robots", "-n", help="ring sizes "
                                               "(repeat the option); default 1e3, 1e5, 1e6"),
    batch: Optional[int] = typer.Option(None, "--batch", "-b", help="rings of 120 robots in "
                                        "the batch rows (default 1000; with --mission 200)"),
    mission: bool = typer.Option(False, "--mission", help="time the mission engine (noise "
                                 "and loss) on its NumPy and fused backends instead"),
    quick: bool = typer.Option(False, help="fewer steps and no 1e6 case"),
    engine: Optional[list[str]] = typer.Option(None, help="fused | numpy | python (repeat); "
                                               "with --mission: mission-fused | "
                                               "mission-numpy"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print a JSON list of rows"),
) -> None:
    """Robot-steps per second and peak memory of each engine, measured in one run."""
    from .sim import fused
    from .studies.bench import default_cases, measure_all, mission_cases, runs_made

    if batch is not None and not 1 <= batch <= 100_000:
        raise InputError(f"--batch must be in 1..100000, got {batch}")
    known = ("mission-fused", "mission-numpy") if mission else ("fused", "numpy", "python")
    engines = tuple(engine) if engine else known
    for e in engines:
        if e not in known:
            raise InputError(f"unknown engine '{e}' (choose from {', '.join(known)})")
    fused_name = "mission-fused" if mission else "fused"
    if fused_name in engines and not fused.available():
        if engine:
            raise InputError("the fused engine needs numba: pip install 'polyformation[compiled]'")
        engines = tuple(e for e in engines if e != fused_name)
    if mission:
        if robots:
            raise InputError("--mission times rings of 120 robots; leave out --robots")
        cases = mission_cases(quick=quick, batch=batch, engines=engines)
    else:
        for n in robots or []:
            if n < 12:
                raise InputError(f"--robots must be >= 12, got {n}")
        cases = default_cases(quick=quick, robots=robots, engines=engines, batch=batch)
    with _progress(not quiet, "benchmarking", total=runs_made(cases),
                   unit="runs") as prog:
        rows = measure_all(cases, repeats=3, progress=prog)
    if json_out:
        sys.stdout.write(json.dumps(rows) + "\n")
        return
    print(bench_table(rows))


@app.command()
def sweep(
    spec: Path = typer.Argument(..., help="sweep spec (TOML)"),
    out: Path = typer.Option(..., help="results: FILE.csv (or FILE.parquet with pyarrow)"),
    scheduler: Optional[str] = typer.Option(None, help="existing Dask scheduler, "
                                            "tcp://HOST:PORT (default: a local cluster)"),
    workers: Optional[int] = typer.Option(None, help="local cluster workers (default: cores)"),
    serial: bool = typer.Option(False, help="run in this process, without Dask"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    json_out: bool = typer.Option(False, "--json", help="print a JSON summary"),
) -> None:
    """Run a grid of runs on Dask, one row per run; resumable with the same --out."""
    from .studies.sweep import load_spec, read_rows, run_sweep

    sp = load_spec(spec)
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if not str(out) or out.is_dir() or out.suffix.lower() not in (".csv", ".parquet"):
        raise InputError(f"--out must be a file ending in .csv or .parquet, got '{out}'")
    check_writable_file(out)
    parquet = out.suffix.lower() == ".parquet"
    if parquet:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise InputError("Parquet output needs pyarrow (pip install pyarrow), or write "
                             "a .csv") from None
    journal = out.with_suffix(".csv") if parquet else out
    total = len(sp.points())
    with _progress(not quiet, "sweep", total=total,
                   completed=len(read_rows(journal)), unit="runs") as prog:
        info = run_sweep(sp, journal, scheduler=scheduler, workers=workers, serial=serial,
                         progress=prog)
    if parquet:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        from .io.files import atomic_target

        with atomic_target(out) as tmp:
            pq.write_table(pacsv.read_csv(str(journal)), str(tmp))
        info["out"] = str(out)
    if json_out:
        _emit_json(info)
        return
    print(f"{info['total']} runs: {info['ran']} ran now, {info['skipped']} already in "
          f"{journal}; results in {info['out']}")


@app.command()
def version() -> None:
    """Print the version."""
    print(__version__)


def _kinds(exc: BaseException) -> set[str]:
    """Class names in an exception's hierarchy (typer may ship click under another module)."""
    return {c.__name__ for c in type(exc).__mro__}


def _one_line(msg: str) -> str:
    """The message with every unprintable character (newlines included) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(msg))


def _interrupted(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is among an exception's causes."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


@contextmanager
def _notices_as_lines():
    """A former name's notice (``registry.notice``, a ``FutureWarning``) as one line on
    stderr, once per command."""
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if text not in seen:
            seen.add(text)
            sys.stderr.write(f"polyform: notice: {text}\n")

    with warnings.catch_warnings():
        warnings.simplefilter("always", FutureWarning)
        warnings.showwarning = show
        yield


def main(argv=None) -> int:
    """Entry point of the ``polyform`` script: one line on stderr and exit 2 for bad input."""
    MADE_FOLDERS.clear()
    rc = 1
    try:
        with held_while_compiling(signal.SIGINT), _notices_as_lines():
            rc = _main(argv)  # (Ctrl-C while numba compiles is raised after the compile)
        return rc
    finally:
        if rc != 0:  # a failed or interrupted command leaves no empty output folder behind
            remove_empty_made()
        MADE_FOLDERS.clear()


def _main(argv) -> int:
    command = typer.main.get_command(app)
    try:
        if _PLUGIN_ERROR is not None:
            raise _PLUGIN_ERROR
        rv = command.main(args=argv, prog_name="polyform", standalone_mode=False)
    except PolyformError as e:
        sys.stderr.write(f"polyform: error: {_one_line(e)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("polyform: interrupted\n")
        return 130
    except MemoryError:
        sys.stderr.write("polyform: error: not enough memory for this run (fewer robots, "
                         "steps or a sparser recording)\n")
        return 2
    except Exception as e:
        if _interrupted(e):  # Ctrl-C inside a library (numba turns it into SystemError)
            sys.stderr.write("polyform: interrupted\n")
            return 130
        kinds = _kinds(e)
        if "Exit" in kinds:
            return int(getattr(e, "exit_code", 0) or 0)
        if "NoArgsIsHelpError" in kinds:
            sys.stdout.write(e.ctx.get_help() + "\n")
            return 0
        if "ClickException" in kinds:
            msg = _one_line(" ".join(e.format_message().split()))
            sys.stderr.write(f"polyform: error: {msg} (see polyform --help)\n")
            return 2
        if "Abort" in kinds:
            sys.stderr.write("polyform: interrupted\n")
            return 130
        raise
    if rv == 130:  # typer turns Ctrl-C into Exit(130), which click returns
        sys.stderr.write("polyform: interrupted\n")
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
