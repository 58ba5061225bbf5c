"""The commands that simulate: ``estimate``, ``stability`` and ``run``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from .. import defaults
from ..errors import InputError
from ..io.scenario import builtin_names, scenario_with_options
from ..model.analysis import PHASES, check_one_chain, stability_report
from ..model.estimators import STRATEGIES, strategy_sigma
from ..model.formation_laws import FORMATION_LAWS
from ..model.ring import Ring
from ..sim.simulation import BACKENDS
from .common import (CRASH, _check_outputs, DELAY, LOSS, MAX_SPEED, NOISE_POSITION, NOISE_VELOCITY, RECORD,
                     PERTURBATION_SEED, SAFETY_RADIUS, SENSING_RADIUS, STALE_MESSAGES,
                     LIVE, LIVE_SPEED, _check_stale_messages, _emit_json, _finite_positive,
                     _live_view, _perturbation_changes, _progress, _safety_changes, _watched,
                     app)
from .printing import _estimate_result, _print_estimate, print_result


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
    from ..io.scenario import read_positions
    from ..sim.engine import run_estimation

    _finite_positive(spread, "--spread")
    strategy = STRATEGIES.canonical(strategy)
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


def _estimate_perturbed(ring, q0, robots, strategy, alpha, dt, max_steps, changes, lost,
                        rho, quiet, json_out) -> None:
    """``estimate`` under perturbations: the mission engine, estimation only."""
    from ..io.scenario import EstimationConfig
    from ..model.perturb import Perturbations
    from ..sim.mission import run_mission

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
    strategy = STRATEGIES.canonical(strategy)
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
    safety_radius: Optional[float] = SAFETY_RADIUS,
    sensing_radius: Optional[float] = SENSING_RADIUS,
    law: Optional[str] = typer.Option(None, help="formation law (a new law gets its own "
                                      "gains): " + FORMATION_LAWS.help()),
    strategy: Optional[str] = typer.Option(None, help="estimation strategy (replaces the "
                                           "scenario's): " + STRATEGIES.help()),
    backend: str = typer.Option("auto", help="the executor: " + BACKENDS.help()),
    record: Optional[Path] = RECORD,
    live: Optional[str] = LIVE,
    live_speed: float = LIVE_SPEED,
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Run a scenario: estimation on every chain, then the formation (with perturbations or
    [[events]]: a mission, every chain on its own)."""
    from ..sim.simulation import expected_steps, run_scenario

    changes = _perturbation_changes(noise_position, noise_velocity, max_speed, delay, loss,
                                    crash, perturbation_seed)
    _check_stale_messages(stale_messages)
    if law is not None:
        law = FORMATION_LAWS.canonical(law)
    sc = scenario_with_options(scenario, shape, radius, polygon, robots, vertices,
                               changes, stale_messages, max_steps, law, strategy)
    safety = _safety_changes(safety_radius, sensing_radius)
    if safety:
        sc = sc.replace(safety=safety)
    _check_outputs(out, record)
    view = _live_view(sc, live, live_speed)
    with _progress(not quiet, f"running {sc.name or scenario}",
                   total=sum(expected_steps(sc, skip_estimation)),
                   at_most=sc.is_mission) as prog:
        result = _watched(view, prog, lambda progress: run_scenario(
            sc, skip_estimation=skip_estimation, force=force, progress=progress,
            stop_when_formed=max_steps is None, backend=backend))
    summary = result.summary()
    written = []
    if out is not None:
        written = result.save(out)
    if record is not None:
        from ..viz.record import write_mcap

        written.append(write_mcap(result, record))
    if json_out:
        _emit_json(summary)
        return
    print_result(result, summary, scenario)
    if written:
        print(f"wrote {len(written)} files" + (f" to {out}" if out is not None else "")
              + (f" (recording {record})" if record is not None else ""))
