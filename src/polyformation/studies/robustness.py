"""The robustness study behind ``polyform robustness``: Monte Carlo runs of the mission engine
under noise, message loss and delay, for both estimators and the formation, and the hexagon
with a robot leaving and another joining. Returns rows, figures and a document; writing them is
``write_robustness``.

Examples
--------
>>> rows = estimation_point("latest", {"noise_position": 1e-4}, runs=4, robots=6)
>>> rows["correct"], rows["wrong"]
(4, 0)
"""

from __future__ import annotations

import time

import numpy as np

from .. import defaults
from ..io.scenario import EstimationConfig, load_scenario
from ..model.perturb import Perturbations
from ..model.ring import Ring
from ..sim.mission import run_mission
from ..viz.plotting import figure_png
from ..viz.report import Document

__all__ = ["estimation_point", "formation_point", "join_leave", "build_study",
           "write_robustness", "STRATEGIES", "PARTS", "work_units", "tolerance_rows",
           "robustness_figures",
           "TOLERANCE_HEADERS"]

STRATEGIES = ("latest", "two-instant")
#: Chain size of the estimation study and its step cap (about three times the ideal stop).
ROBOTS = 10
CAP = 6000
#: Averaging window of the smoothed estimator.
SMOOTHING = 300
#: "Tolerates": at least this share of runs correct (estimation) or converged (formation).
TOLERATES = 0.99


def _grids(quick: bool) -> dict:
    if quick:
        return {"noise_velocity": [0.0, 1e-3, 1e-2], "noise_position": [1e-3, 1e-2],
                "loss": [1e-2, 0.1], "delay": [1, 2], "f_noise": [0.0, 1e-3],
                "f_loss": [0.0, 0.5], "f_delay": [0, 2, 8]}
    return {"noise_velocity": [0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2],
            "noise_position": [1e-4, 1e-3, 1e-2, 3e-2],
            "loss": [1e-3, 1e-2, 5e-2, 0.1, 0.2, 0.3],
            "delay": [1, 2, 3, 4],
            "f_noise": [0.0, 1e-4, 1e-3, 1e-2, 1e-1],
            "f_loss": [0.0, 0.1, 0.3, 0.5, 0.7, 0.9],
            "f_delay": [0, 1, 2, 3, 4, 6, 8, 12]}


def estimation_point(strategy: str, perturbation: dict, *, runs: int, robots: int = ROBOTS,
                     smoothing: int = 1, stale: str = "reuse", cap: int = CAP,
                     seed: int = 0) -> dict:
    """``runs`` estimations of one chain of ``robots`` (paper's alpha, dt; random starts in
    ``[-10, 10]^2``) under one perturbation: how many stopped on the right count, on a wrong one,
    or never (within ``cap`` steps), and the median stopping step of those that stopped.

    Examples
    --------
    >>> estimation_point("two-instant", {"delay": 1}, runs=2)["wrong"]
    2
    """
    ring = Ring.single_chain(robots)
    moving = np.random.default_rng(seed).uniform(-10, 10, (runs, robots - 1, 2))
    cfg = EstimationConfig(strategy=strategy, max_steps=cap, smoothing=smoothing,
                           stale_messages=stale)
    res = run_mission(ring, [[1.0, 0.0], [-1.0, 0.0]], Ring.single_chain_positions(moving),
                      estimation=cfg, perturbations=Perturbations(**perturbation, seed=seed),
                      history=False, record_every=cap)
    mine = [e for e in res.estimates if e["chain"] == [0, robots]]
    stopped = [e for e in mine if not e["forced"]]
    correct = sum(e["estimate"] == robots for e in stopped)
    steps = [e["stopped"] for e in stopped if e["estimate"] == robots]
    return {"phase": "estimation", "strategy": strategy, **perturbation,
            "smoothing": smoothing, "stale_messages": stale, "runs": runs,
            "correct": correct, "wrong": len(stopped) - correct,
            "no_stop": runs - len(stopped),
            "median_steps": float(np.median(steps)) if steps else None}


def formation_point(perturbation: dict, *, runs: int, seed: int = 0) -> dict:
    """``runs`` formations of the 7-robot experiment (true counts, its alpha, dt, 1500 steps,
    random starts) under one perturbation: how many end within the tolerance, and the median
    and 95th percentile of the final vertex error.

    Examples
    --------
    >>> formation_point({"loss": 0.3}, runs=3)["converged"]
    3
    """
    sc = load_scenario("triangle-7")
    ring = sc.ring()
    s = sc.initial.spread
    q0 = np.random.default_rng(seed).uniform(-s, s, (runs, ring.n, 2))
    res = run_mission(ring, sc.desired_r_star(), q0, estimation=sc.estimation,
                      formation=sc.formation, counts=ring.chain_sizes,
                      perturbations=Perturbations(**perturbation, seed=seed), history=False,
                      record_every=sc.formation.max_steps)
    err = np.asarray(res.max_error[-1], dtype=float)
    return {"phase": "formation", **perturbation, "runs": runs,
            "converged": int(np.sum(err < sc.formation.tolerance)),
            "median_error": float(np.median(err)),
            "p95_error": float(np.quantile(err, 0.95))}


def join_leave(quick: bool = False):
    """The hexagon of 120 robots: a robot leaves after the formation has settled, another joins
    later; the mission, and the recovery time after each event.

    Examples
    --------
    >>> res = join_leave(quick=True)
    >>> [r["recovered_instant"] is not None for r in res.recovery()]
    [True, True]
    """
    name = "triangle-7" if quick else "hexagon-120"
    sc = load_scenario(name)
    if quick:
        events = [{"step": 600, "leave": 3}, {"step": 1200,
                                                "join": {"after": 5, "position": [0.5, 0.5]}}]
        form = sc.formation.model_copy(update={"max_steps": 2000})
    else:
        events = [{"step": 16000, "leave": 30},
                  {"step": 28000, "join": {"after": 70, "position": [0.0, 0.0]}}]
        form = sc.formation.model_copy(update={"max_steps": 40000})
    res = run_mission(sc.ring(), sc.desired_r_star(), sc.initial_positions(),
                      estimation=sc.estimation, formation=form, events=events)
    res.name = name
    return res


PARTS = ("estimation", "formation", "join-leave")


def work_units(quick: bool, parts=PARTS) -> int:
    """How many points ``build_study`` computes (for a progress bar).

    Examples
    --------
    >>> work_units(True, parts=("formation",))
    7
    """
    g = _grids(quick)
    s = len(STRATEGIES)
    units = 0
    if "estimation" in parts:
        units += (s * 2 * (len(g["noise_velocity"]) + len(g["noise_position"]))
                  + s * 2 * (len(g["loss"]) + len(g["delay"])))
    if "formation" in parts:
        units += len(g["f_noise"]) + len(g["f_loss"]) + len(g["f_delay"])
    return units + ("join-leave" in parts)


def _largest(rows, key, ok):
    """The largest value of ``key`` such that it and every smaller one in the grid pass
    (``None`` when even the smallest fails)."""
    best = None
    for r in sorted(rows, key=lambda r: r[key]):
        if not ok(r):
            break
        best = r[key]
    return best


def build_study(quick: bool = False, runs: int = 200, parts=PARTS, progress=None) -> dict:
    """Compute every point of the study; returns ``{"rows", "tolerates", "join_leave",
    "elapsed_s", "runs", "quick", "parts"}`` (``join_leave`` is the mission result or None).

    Examples
    --------
    >>> study = build_study(quick=True, runs=2, parts=("formation",))
    >>> study["tolerates"]["formation_delay"] >= 2
    True
    """
    for part in parts:
        if part not in PARTS:
            raise ValueError(f"unknown part {part!r} (choose from {', '.join(PARTS)})")
    t0 = time.perf_counter()
    g = _grids(quick)
    cap = 3000 if quick else CAP
    rows = []

    def done(row):
        rows.append(row)
        if progress is not None:
            progress(1)

    if "estimation" in parts:
        for strategy in STRATEGIES:
            for smoothing in (1, SMOOTHING):
                for key in ("noise_velocity", "noise_position"):
                    for value in g[key]:
                        done(estimation_point(strategy, {key: value}, runs=runs, cap=cap,
                                              smoothing=smoothing))
            for stale in ("reuse", "alternate"):
                for key in ("loss", "delay"):
                    for value in g[key]:
                        done(estimation_point(strategy, {key: value}, runs=runs, cap=cap,
                                              stale=stale))
    if "formation" in parts:
        for key, grid in (("noise_position", "f_noise"), ("loss", "f_loss"),
                          ("delay", "f_delay")):
            for value in g[grid]:
                done(formation_point({key: value}, runs=runs))
    mission = None
    if "join-leave" in parts:
        mission = join_leave(quick)
        if progress is not None:
            progress(1)

    def good(r):
        return r["correct"] >= TOLERATES * r["runs"]

    def converges(r):
        return r["converged"] >= TOLERATES * r["runs"]

    tolerates: dict = {}
    if "estimation" in parts:
        for key in ("loss", "delay"):
            tolerates[f"estimation_{key}"] = {
                f"{strategy}, {stale}": _largest(
                    [r for r in rows if r["phase"] == "estimation" and key in r
                     and r["strategy"] == strategy and r["stale_messages"] == stale], key, good)
                for strategy in STRATEGIES for stale in ("reuse", "alternate")}
    if "formation" in parts:
        form = [r for r in rows if r["phase"] == "formation"]
        for key in ("loss", "delay"):
            tolerates[f"formation_{key}"] = _largest([r for r in form if key in r], key,
                                                     converges)
    return {"rows": rows, "tolerates": tolerates, "join_leave": mission, "runs": runs,
            "quick": quick, "parts": list(parts), "elapsed_s": time.perf_counter() - t0}


def _rate(r):
    return (r["correct"] / r["runs"], r["wrong"] / r["runs"], r["no_stop"] / r["runs"])


#: One colour and one marker per (estimator, variant) series of the estimation figures.
SERIES_STYLE = (("tab:blue", "o"), ("tab:orange", "s"), ("tab:green", "^"), ("tab:purple", "D"))


def _figures(study) -> dict:
    """The report's figures as PNG bytes (``robustness_figures`` draws them)."""
    figs = {name: figure_png(fig, dpi=100) for name, fig in robustness_figures(study).items()}
    if study["join_leave"] is not None:
        figs["join-leave.png"] = figure_png(study["join_leave"].plot(), dpi=100)
    return figs


def robustness_figures(study) -> dict:
    """The estimation and formation figures of a study as matplotlib figures, by file name.
    Every series has its own colour and marker (correct: filled, solid; wrong: hollow,
    dotted); delays, a few integers, are drawn as points with integer ticks and no lines
    between them.

    Examples
    --------
    >>> rows = [{"phase": "formation", "delay": d, "median_error": 1e-4, "p95_error": 1e-3}
    ...         for d in (0, 1, 2)]
    >>> sorted(robustness_figures({"rows": rows}))
    ['formation.png']
    """
    from ..viz.plotting import _STYLE, plt

    rows = [r for r in study["rows"] if r["phase"] == "estimation"]
    form = [r for r in study["rows"] if r["phase"] == "formation"]
    figs = {}
    with plt.rc_context(_STYLE):
        if rows:
            figs.update(_estimation_figures(rows))
        if form:
            figs["formation.png"] = _formation_figure(form)
    return figs


def _panel(ax, rows, key, variant, values, label_of, xlog=True) -> None:
    """Share of runs right and wrong against ``key``, one series per estimator and variant."""
    from matplotlib.ticker import MaxNLocator

    series = [(strategy, v) for strategy in STRATEGIES for v in values]
    for j, (strategy, v) in enumerate(series):
        sel = sorted((r for r in rows if key in r and r["strategy"] == strategy
                      and r[variant] == v), key=lambda r: r[key])
        if not sel:
            continue
        color, marker = SERIES_STYLE[j % len(SERIES_STYLE)]
        if xlog:
            x, ls = [max(r[key], 1e-6) for r in sel], ("-", ":")
        else:  # a few integers: points side by side, no line between them
            x, ls = [r[key] + 0.08 * (j - (len(series) - 1) / 2) for r in sel], ("none",) * 2
        name = f"{strategy}, {label_of(v)}"
        ax.plot(x, [_rate(r)[0] for r in sel], linestyle=ls[0], marker=marker, ms=5,
                color=color, label=f"{name}: right")
        ax.plot(x, [_rate(r)[1] for r in sel], linestyle=ls[1], marker=marker, ms=6,
                color=color, markerfacecolor="none", label=f"{name}: wrong")
    if xlog:
        ax.set_xscale("log")
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("share of runs")
    ax.grid(alpha=0.3)


def _estimation_figures(rows) -> dict:
    from ..viz.plotting import plt

    def smooth(v):
        return "single" if v == 1 else f"L={v}"

    figs = {}
    fig, axes = plt.subplots(1, 2, figsize=(12.5, 4.4), constrained_layout=True)
    _panel(axes[0], rows, "noise_velocity", "smoothing", (1, SMOOTHING), smooth)
    axes[0].set_xlabel("velocity noise std [m/s] (excitation 1 m/s; 0 drawn at 1e-6)")
    axes[0].set_title(f"estimation of {ROBOTS} robots vs velocity noise")
    _panel(axes[1], rows, "noise_position", "smoothing", (1, SMOOTHING), smooth)
    axes[1].set_xlabel("relative-position noise std [m]")
    axes[1].set_title("vs position noise")
    _legend_beside(axes[1])
    figs["estimation-noise.png"] = fig

    fig, axes = plt.subplots(1, 2, figsize=(12.5, 4.4), constrained_layout=True)
    _panel(axes[0], rows, "loss", "stale_messages", ("reuse", "alternate"), str)
    axes[0].set_xlabel("message loss probability")
    axes[0].set_title(f"estimation of {ROBOTS} robots vs loss")
    _panel(axes[1], rows, "delay", "stale_messages", ("reuse", "alternate"), str, xlog=False)
    axes[1].set_xlabel("delay [steps]")
    axes[1].set_title("vs delay")
    _legend_beside(axes[1])
    figs["estimation-loss-delay.png"] = fig
    return figs


def _legend_beside(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))


def _formation_figure(form):
    from matplotlib.ticker import MaxNLocator

    from ..viz.plotting import plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.0), constrained_layout=True)
    for ax, key, xlabel in zip(axes, ("noise_position", "loss", "delay"),
                               ("relative-position noise std [m]", "loss probability",
                                "delay [steps]")):
        sel = sorted((r for r in form if key in r), key=lambda r: r[key])
        x = [r[key] for r in sel]
        ls = ("-", "--")
        if key == "noise_position":
            x = [max(v, 1e-6) for v in x]
            ax.set_xscale("log")
        elif key == "delay":  # integers: points, no line between them
            ls = ("none", "none")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.semilogy(x, [max(r["median_error"], 1e-16) for r in sel], linestyle=ls[0],
                    marker="o", color="tab:blue", label="median final error")
        ax.semilogy(x, [max(r["p95_error"], 1e-16) for r in sel], linestyle=ls[1],
                    marker="s", color="tab:orange", markerfacecolor="none",
                    label="95th percentile")
        ax.axhline(defaults.FORMATION_TOLERANCE, color="0.4", ls=":", label="tolerance")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("final vertex error [m]")
        ax.grid(alpha=0.3)
    axes[0].set_title("formation (7 robots) vs noise")
    axes[1].set_title("vs loss")
    axes[2].set_title("vs delay")
    axes[0].legend()
    return fig


def _steps(r) -> str:
    return "-" if r["median_steps"] is None else f"{r['median_steps']:.0f}"


TOLERANCE_HEADERS = ["what", "estimator, stale messages", "tolerates up to"]


def tolerance_rows(tol: dict) -> list[list]:
    """The rows of the table of largest tolerated loss and delay (``study["tolerates"]``):
    what, estimator and stale-message variant (``-`` for the formation), and the value
    (``"none"`` when even the grid's smallest value fails).

    Examples
    --------
    >>> tolerance_rows({"estimation_delay": {"latest, reuse": None}, "formation_loss": 0.3})
    [['estimation, delay [steps]', 'latest, reuse', 'none'], ['formation (7 robots, sigma = 1), loss probability', '-', 0.3]]
    """
    rows = []
    for key, label in (("estimation_loss", "estimation, loss probability"),
                       ("estimation_delay", "estimation, delay [steps]")):
        for variant, value in tol.get(key, {}).items():
            rows.append([label, variant, "none" if value is None else value])
    for key, label in (("formation_loss", "loss probability"),
                       ("formation_delay", "delay [steps]")):
        if key in tol:
            rows.append([f"formation (7 robots, sigma = 1), {label}", "-",
                         "none" if tol[key] is None else tol[key]])
    return rows


def _document(study) -> Document:
    rows, tol = study["rows"], study["tolerates"]
    est = [r for r in rows if r["phase"] == "estimation"]
    form = [r for r in rows if r["phase"] == "formation"]
    doc = Document("Robustness: noise, limits, lost messages, robots leaving and joining")
    doc.para(f"Generated by `polyform robustness{' --quick' if study['quick'] else ''} "
             f"--runs {study['runs']}` in {study['elapsed_s']:.0f} s. Every point is "
             f"{study['runs']} Monte Carlo runs of the mission engine (random starts, "
             "independent noise and losses), which moves robots by the same law code as every "
             "other engine. [robustness-model.md](robustness-model.md) says what each "
             "perturbation does and how a chain counts itself again.")
    if tol:
        doc.heading("Largest tolerated loss and delay")
        doc.para(f"'Tolerates' means that at least {TOLERATES:.0%} of the runs end right at "
                 "that value and at every smaller one of the grid: the exact count "
                 "(estimation), within the tolerance (formation). The grid's largest value is "
                 "a lower bound; 'none' means even the smallest value of the grid fails.")
        doc.table(TOLERANCE_HEADERS, tolerance_rows(tol))
    if est:
        doc.heading("Estimation under noise")
        doc.para(f"A chain of {ROBOTS} robots at the paper's alpha = 0.5, dt = 0.01, "
                 f"excitation 1 m/s, step cap {CAP if not study['quick'] else 3000}. 'single' "
                 f"is the paper's estimator (one measurement per step); 'L={SMOOTHING}' "
                 f"averages the demodulated measurement (`[estimation] smoothing = "
                 f"{SMOOTHING}`).")
        doc.figure("estimation-noise.png", "Share of runs that stop on the right count "
                   "(circles) and on a wrong one (crosses), against noise.")
        doc.table(["strategy", "noise", "smoothing", "correct", "wrong", "no stop",
                   "median steps"], [
            [r["strategy"], (f"velocity {r['noise_velocity']:g}" if "noise_velocity" in r
                             else f"position {r['noise_position']:g}"), r["smoothing"],
             r["correct"], r["wrong"], r["no_stop"], _steps(r)]
            for r in est if "noise_velocity" in r or "noise_position" in r])
        doc.heading("Estimation under loss and delay")
        doc.para("'reuse' keeps the last value received as it is (the plain model); "
                 "'alternate' (`[estimation] stale_messages = \"alternate\"`) takes a value a "
                 "instants old times (-1)^a while the chain is being counted, since the "
                 "excitation alternates in sign.")
        doc.figure("estimation-loss-delay.png", "Share of runs right (circles) and wrong "
                   "(crosses) against loss and delay.")
        doc.table(["strategy", "perturbation", "stale messages", "correct", "wrong", "no stop",
                   "median steps"], [
            [r["strategy"], (f"loss {r['loss']:g}" if "loss" in r else f"delay {r['delay']}"),
             r["stale_messages"], r["correct"], r["wrong"], r["no_stop"], _steps(r)]
            for r in est if "loss" in r or "delay" in r])
    if form:
        doc.heading("Formation")
        doc.para("The 7-robot experiment (alpha = 0.3, dt = 0.2, sigma = 1, 1500 steps, true "
                 "counts, random starts in [-2, 2]^2).")
        doc.figure("formation.png", "Final vertex error against noise, loss and delay.")
        doc.table(["perturbation", "converged", "median final error [m]",
                   "95th percentile [m]"], [
            [", ".join(f"{k} {r[k]:g}" for k in ("noise_position", "loss", "delay") if k in r),
             f"{r['converged']}/{r['runs']}", f"{r['median_error']:.3g}",
             f"{r['p95_error']:.3g}"] for r in form])
    _join_leave_section(doc, study["join_leave"])
    return doc


def _join_leave_section(doc, mission) -> None:
    if mission is not None:
        doc.heading("A robot leaves, another joins")
        rec = mission.recovery()
        doc.para(f"{mission.name}, first estimates complete at t = "
                 f"{mission.formation_start * mission.dt:.1f} s. " + "; ".join(
                     f"{r['event']} (t = {r['instant'] * mission.dt:.1f} s): "
                     + ("not back within tolerance" if r["recovery_time"] is None else
                        f"back within {mission.tolerance:g} m after {r['recovery_time']:.1f} s")
                     for r in rec) + ".")
        doc.table(["chain", "true size", "estimate", "started", "stopped", "trigger"], [
            [f"{e['chain'][0]} -> {e['chain'][1]}", e["robots"], e["estimate"], e["started"],
             e["stopped"], e["trigger"]] for e in mission.estimates])
        doc.figure("join-leave.png", "Final formation and the largest vertex error over time; "
                   "dashed lines mark the events.")


def write_robustness(study, out_dir) -> list:
    """Write ``robustness.md``, ``robustness.html``, ``robustness.json`` and the figures into
    ``out_dir``, each atomically.

    Examples
    --------
    >>> import tempfile
    >>> study = build_study(quick=True, runs=2, parts=("formation",))
    >>> sorted(f.name for f in write_robustness(study, tempfile.mkdtemp()))
    ['formation.png', 'robustness.html', 'robustness.json', 'robustness.md']
    """
    import json
    from pathlib import Path

    from ..io.files import atomic_write_bytes

    out = Path(out_dir)
    figs = _figures(study)
    doc = _document(study)
    written = [atomic_write_bytes(out / name, data) for name, data in figs.items()]
    written.append(atomic_write_bytes(out / "robustness.md", doc.markdown().encode()))
    written.append(atomic_write_bytes(out / "robustness.html", doc.html(figs).encode()))
    data = {k: study[k] for k in ("rows", "tolerates", "runs", "quick", "parts", "elapsed_s")}
    mission = study["join_leave"]
    data["join_leave"] = None if mission is None else mission.summary()
    written.append(atomic_write_bytes(out / "robustness.json",
                                      (json.dumps(data, indent=2) + "\n").encode()))
    return written
