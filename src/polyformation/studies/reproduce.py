"""``polyform reproduce``: regenerate Section V of the paper and check every claim against runs.

``build_report(quick)`` runs every experiment (seeded, deterministic), makes the figures and
returns a ``Reproduction``: PNG figures, a list of claims with measured values and verdicts, and
a ``Document`` rendered to Markdown and self-contained HTML. Every number in the report comes from
these runs.

Examples
--------
>>> rep = build_report(quick=True, parts=("stability",))
>>> sorted(rep.figures)
['stability.png']
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import matplotlib
import numpy as np

from .._version import __version__
from ..io.scenario import BUILTIN
from ..model.estimators import estimate_count, steady_ratio
from ..model.ring import Ring
from ..model.stability import (
    formation_modes,
    formation_spectral_radius,
    max_stable_delta,
    mode_radii,
    paper_bound,
    path_modes,
)
from ..sim.engine import run_estimation
from ..sim.simulation import run_scenario
from ..viz.plotting import figure_png
from ..viz.report import Document
from .claims import Claim, _claims

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import SymLogNorm  # noqa: E402

__all__ = ["Claim", "Reproduction", "build_report", "write_reproduction", "work_units", "PARTS"]

PARTS = ("fig3", "fig4", "fig5", "hexagon", "experiment", "stability")
STRATS = ("latest", "two-instant")
LABEL = {"latest": "latest, Thm 2 (3.36)", "two-instant": "two-instant, Thm 4 corrected (3.55)",
         "two-instant-as-printed": "two-instant as printed"}
COLOR = {"latest": "tab:blue", "two-instant": "tab:orange", "two-instant-as-printed": "tab:red"}
STYLE = {"font.size": 11, "axes.titlesize": 12, "axes.labelsize": 11, "legend.fontsize": 9}


@dataclass
class Reproduction:
    """Figures (PNG bytes by file name), claims, the document, and run facts."""

    figures: dict = field(default_factory=dict)
    claims: list = field(default_factory=list)
    document: Document | None = None
    facts: dict = field(default_factory=dict)

    def claims_json(self) -> dict:
        return {"version": __version__, "quick": self.facts.get("quick"),
                "claims": [asdict(c) for c in self.claims]}


# ------------------------------------------------------------------------------------------
# Fig. 3: estimate over time, 20-robot chain


def fig3(ctx):
    n, alpha, dt = 20, 0.5, 0.01
    ring = Ring.single_chain(n)
    q0 = Ring.single_chain_positions(np.random.default_rng(3).uniform(-10, 10, (n - 1, 2)))
    runs = {s: run_estimation(ring, q0, strategy=s, alpha=alpha, dt=dt, continue_for=0.5,
                              record_every=None) for s in STRATS}
    horizon = max(r.horizon for r in runs.values())
    runs["two-instant-as-printed"] = run_estimation(ring, q0, strategy="two-instant-as-printed",
                                                    alpha=alpha, dt=dt, max_steps=horizon,
                                                    record_every=None)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
        for z, s in enumerate(("two-instant-as-printed", "two-instant", "latest")):
            r = runs[s]
            t = np.arange(r.value.shape[0]) * dt
            ax.plot(t, r.value[:, 0], color=COLOR[s], lw=0.8, alpha=0.85, zorder=z + 1,
                    label=LABEL[s])
            k = r.stopped_step[0]
            if k >= 0:
                ax.plot(k * dt, r.value[k, 0], "o", color=COLOR[s], ms=7, zorder=5,
                        markeredgecolor="k",
                        label=f"stop rule fires: {r.estimate[0]} at {k * dt:.1f} s")
        ax.axhline(n, color="k", ls=":", lw=1, label=f"truth n = {n}")
        ax.set_ylim(0, 2 * n)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("estimated chain size n")
        ax.set_title(f"Fig. 3: estimate over time, {n}-robot chain, dt = {dt} s, alpha = {alpha}")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    ctx.figures["fig3_estimates.png"] = figure_png(fig, dpi=100)
    out = {}
    for s, r in runs.items():
        st = int(r.stopped_step[0])
        settle = int(r.settled_step([n, 1])[0])
        out[s] = {"estimate": int(r.estimate[0]), "stopped_s": st * dt if st >= 0 else None,
                  "settled_s": settle * dt if settle >= 0 else None,
                  "final_value": float(r.value[-1, 0])}
    ctx.facts["fig3"] = out
    ctx.tick(1)


# ------------------------------------------------------------------------------------------
# Fig. 4: convergence time against chain size


def _convergence_times(strategy, sizes, seeds, alpha, dt, progress):
    """Settle and stop times [s], arrays (len(seeds), len(sizes)), and wrong-stop count."""
    settle = np.full((len(seeds), len(sizes)), np.nan)
    stop = np.full_like(settle, np.nan)
    wrong = 0
    final_ratio = np.full_like(settle, np.nan)
    for g in range(0, len(sizes), 5):
        group = sizes[g:g + 5]
        ring = Ring.from_chain_sizes(group)
        q0 = np.stack([np.random.default_rng(1000 + s).uniform(-10, 10, (ring.n, 2))
                       for s in seeds])
        # every chain of the ring starts at a vertex robot; the chains do not interact
        est = run_estimation(ring, q0, strategy=strategy, alpha=alpha, dt=dt, continue_for=0.1,
                             record_every=None, history=False, truth=group)
        truth = np.broadcast_to(group, est.estimate.shape)
        st = est.settled
        settle[:, g:g + len(group)] = np.where(st >= 0, st * dt, np.nan)
        stop[:, g:g + len(group)] = np.where(est.stopped_step >= 0, est.stopped_step * dt, np.nan)
        final_ratio[:, g:g + len(group)] = est.ratio[-1]
        wrong += int((est.estimate != truth).sum())
        if progress:
            progress(1)
    return settle, stop, wrong, final_ratio


def fig4(ctx):
    alpha, dt = 0.5, 0.01
    sizes = np.arange(5, 26, 5) if ctx.quick else np.arange(5, 31)
    many = 8 if ctx.quick else 100
    few = 5 if not ctx.quick else 3
    seeds = list(range(many))
    res = {}
    for s in STRATS:
        settle, stop, wrong, ratio = _convergence_times(s, sizes, seeds, alpha, dt, ctx.tick)
        res[s] = {"settle": settle, "stop": stop, "wrong": wrong, "ratio": ratio}
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), constrained_layout=True)
        ax = axes[0]
        for s in STRATS:
            d = res[s]["settle"][:few]
            mean = np.nanmean(d, axis=0)
            ax.errorbar(sizes, mean, yerr=[mean - np.nanmin(d, 0), np.nanmax(d, 0) - mean],
                        color=COLOR[s], marker="o", ms=4, capsize=3, label=f"{LABEL[s]}")
        ax.set_xlabel("chain size n (robots)")
        ax.set_ylabel("convergence time [s]")
        ax.set_title(f"Fig. 4 as in the paper: mean of {few} runs (bars: min to max)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax = axes[1]
        for s in STRATS:
            d = res[s]["settle"]
            lo, med, hi = np.nanpercentile(d, [5, 50, 95], axis=0)
            ax.fill_between(sizes, lo, hi, color=COLOR[s], alpha=0.2)
            ax.plot(sizes, med, color=COLOR[s], lw=1.6, label=f"{s}: settled, median, 5-95%")
            ax.plot(sizes, np.nanmedian(res[s]["stop"], 0), color=COLOR[s], ls="--", lw=1.2,
                    label=f"{s}: online stop rule, median")
        ax.set_yscale("log")
        ax.set_xlabel("chain size n (robots)")
        ax.set_ylabel("time [s]")
        ax.set_title(f"{many} runs per size: the distribution")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    ctx.figures["fig4_convergence.png"] = figure_png(fig, dpi=100)
    ctx.facts["fig4"] = {
        "sizes": sizes.tolist(), "runs": many, "paper_runs": few,
        "mean_settle_few": {s: np.nanmean(res[s]["settle"][:few], 0).tolist() for s in STRATS},
        "median_settle": {s: np.nanmedian(res[s]["settle"], 0).tolist() for s in STRATS},
        "median_stop": {s: np.nanmedian(res[s]["stop"], 0).tolist() for s in STRATS},
        "wrong": {s: res[s]["wrong"] for s in STRATS},
        "total": int(many * len(sizes)),
        "final_ratio_mean": {s: np.nanmean(res[s]["ratio"], 0).tolist() for s in STRATS},
    }


# ------------------------------------------------------------------------------------------
# Fig. 5: sensitivity


def fig5(ctx):
    delta = 0.005
    ns = np.arange(2, 41)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.6), constrained_layout=True)
        sens = {}
        for s in STRATS:
            ratio = np.array([steady_ratio(n, delta, s) for n in ns])
            change = np.array([(steady_ratio(n + 1, delta, s) - steady_ratio(n, delta, s))
                               / steady_ratio(n, delta, s) for n in ns])
            sens[s] = {"ratio": ratio, "change": change}
            axes[0].plot(ns, ratio, color=COLOR[s], lw=1.6, label=f"{LABEL[s]}: exact")
            axes[1].semilogy(ns, change, color=COLOR[s], lw=1.6, label=LABEL[s])
        f4 = ctx.facts.get("fig4")
        if f4:
            for s in STRATS:
                axes[0].plot(f4["sizes"], f4["final_ratio_mean"][s], "o", color=COLOR[s], ms=5,
                             mfc="none", label=f"{s}: measured (Fig. 4 runs, mean)")
        axes[0].set_xlabel("chain size n (robots)")
        axes[0].set_ylabel(r"$|v_{n'}| / |v_{n'+1}|$ at steady state")
        axes[0].set_title("Fig. 5: steady ratio against chain size (alpha dt = 0.005)")
        axes[0].legend(fontsize=8)
        axes[0].grid(alpha=0.3)
        axes[1].set_xlabel("chain size n (robots)")
        axes[1].set_ylabel("relative change of the ratio per added robot")
        axes[1].set_title("Sensitivity: what one more robot changes")
        axes[1].legend(fontsize=8)
        axes[1].grid(alpha=0.3, which="both")
    ctx.figures["fig5_sensitivity.png"] = figure_png(fig, dpi=100)
    i20 = int(np.where(ns == 20)[0][0])
    ctx.facts["fig5"] = {s: {"change_at_20": float(sens[s]["change"][i20]),
                             "change_at_40": float(sens[s]["change"][-1])} for s in STRATS}
    # cost of evaluating each formula (median of 5 timings over 1e6 ratios)
    ratios = np.random.default_rng(0).uniform(0.5, 0.9, 1_000_000)
    cost = {}
    for s in STRATS:
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            estimate_count(ratios, delta, s)
            ts.append(time.perf_counter() - t)
        cost[s] = float(np.median(ts))
    ctx.facts["fig5"]["formula_seconds_per_1e6"] = cost
    ctx.tick(1)


# ------------------------------------------------------------------------------------------
# Figs. 6-8: the hexagon


def hexagon(ctx):
    from ..viz.plotting import plot_snapshots, plot_vertex_errors, plot_vertex_speeds

    base = BUILTIN["hexagon-120"]
    r1 = run_scenario(base, skip_estimation=True)
    conv = int(r1.formation.converged_step())
    dt = r1.formation.dt
    times = [0, 50, 100, 150] + ([conv * dt] if conv >= 0 else [])
    ctx.figures["fig6_hexagon_snapshots.png"] = figure_png(plot_snapshots(r1, times=times), dpi=100)
    ctx.figures["fig7_hexagon_errors.png"] = figure_png(plot_vertex_errors(r1), dpi=100)
    ctx.figures["fig8_hexagon_speeds.png"] = figure_png(plot_vertex_speeds(r1), dpi=100)
    err = r1.formation.max_error
    at = {t: float(err[int(round(t / dt))]) for t in (50, 100, 150)}
    ctx.tick(1)
    # the same with sigma = 2: refused as unstable; forced for a short run to show it
    sig2 = dict(base, formation=dict(base["formation"], sigma=2, max_steps=1200))
    r2 = run_scenario(sig2, skip_estimation=True, force=True)
    rho2 = formation_spectral_radius(20, 0.025, 2)
    e2 = r2.formation.max_error
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(8, 4.2), constrained_layout=True)
        t = np.arange(e2.size) * dt
        ax.semilogy(t, e2, color="tab:red", label="sigma = 2: max vertex error")
        ax.semilogy(t, e2[200] * rho2 ** (np.arange(e2.size) - 200), "k--", lw=1,
                    label=f"exact spectral radius {rho2:.5f} per step")
        ax.semilogy(np.arange(err.size)[: e2.size] * dt, err[: e2.size], color="tab:blue",
                    label="sigma = 1 (same start)")
        ax.set_xlabel("time since formation start [s]")
        ax.set_ylabel("max vertex error [m]")
        ax.set_title("Hexagon with sigma = 2 at alpha = 0.5, dt = 0.05: unstable (forced run)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, which="both")
    ctx.figures["fig7b_hexagon_sigma2.png"] = figure_png(fig, dpi=100)
    ctx.tick(1)
    # the whole pipeline, estimation included (the built-in run)
    full = run_scenario("hexagon-120").summary()
    ctx.tick(1)
    ctx.facts["hexagon"] = {
        "converged_s": conv * dt if conv >= 0 else None, "error_at": at,
        "peak_error": float(err.max()), "peak_at_s": float(err.argmax() * dt),
        "final_max_speed": float(r1.formation.max_speed[-1]),
        "final_error": float(err[-1]),
        "sigma2_radius": rho2, "sigma2_limit": max_stable_delta(formation_modes(20), 2),
        "sigma2_error_end": float(e2[-1]), "sigma2_seconds": float((e2.size - 1) * dt),
        "full_run": full,
    }


# ------------------------------------------------------------------------------------------
# Section V-C: the 7-robot experiment


def experiment(ctx):
    from ..sim.simulation import target_polygon
    from ..viz.plotting import _draw_ring

    base = BUILTIN["triangle-7"]
    ring = Ring(7, (0, 2, 5))
    seeds = range(10 if ctx.quick else 50)
    q0 = np.stack([np.random.default_rng(s).uniform(-2, 2, (7, 2)) for s in seeds])
    ests = {s: run_estimation(ring, q0, strategy=s, alpha=0.1, dt=1.0, continue_for=0.5,
                              record_every=None) for s in STRATS}
    r_star = np.array(base["r_star"], float)
    forms = {sig: run_scenario(dict(base, formation=dict(base["formation"], sigma=sig)))
             for sig in (1, 2)}
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 4, figsize=(17, 4.2), constrained_layout=True)
        for ax, s in zip(axes[:2], STRATS):
            e = ests[s]
            t = np.arange(e.value.shape[0]) * 1.0
            for i, size in enumerate(ring.chain_sizes):
                (ln,) = ax.plot(t, e.value[:, 0, i], lw=1.2, label=f"chain {i} (n = {size})")
                ax.axhline(size, color=ln.get_color(), ls=":", lw=0.8)
            ax.set_ylim(0, 6)
            ax.set_xlabel("time [s] (dt = 1 s)")
            ax.set_ylabel("estimate")
            ax.set_title(f"estimation, {s}")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        f = forms[1]
        _draw_ring(axes[2], f.formation.q, ring, target_polygon(ring, r_star, f.formation.q[0]),
                   title="formation, sigma = 1: final shape")
        axes[2].legend(fontsize=7, loc="best")
        for sig, r in forms.items():
            tt = np.arange(r.formation.steps + 1) * r.formation.dt
            axes[3].semilogy(tt, np.maximum(r.formation.max_error, 1e-16),
                             label=f"sigma = {sig}")
        axes[3].axhline(1e-3, color="k", ls=":", lw=1, label="tolerance 1e-3")
        axes[3].set_xlabel("time since formation start [s] (dt = 0.2 s)")
        axes[3].set_ylabel("max vertex error [m]")
        axes[3].set_title("formation errors")
        axes[3].legend(fontsize=8)
        axes[3].grid(alpha=0.3, which="both")
        fig.suptitle("Section V-C: 7 robots, triangle, S = {0, 2, 5}")
    ctx.figures["fig9_experiment.png"] = figure_png(fig, dpi=100)
    # even distribution of the in-between robots
    q = forms[1].formation.q
    dev = 0.0
    for i in range(ring.m):
        start = q[ring.vertices[i]]
        step = r_star[i] / ring.chain_sizes[i]
        for k, rb in enumerate(ring.chain_robots(i)):
            dev = max(dev, float(np.linalg.norm(q[rb] - (start - k * step))))
    ctx.facts["experiment"] = {
        "runs": len(q0),
        "correct": {s: int((ests[s].estimate == [2, 3, 2]).all(axis=1).sum()) for s in STRATS},
        "max_stop_s": {s: float(ests[s].stopped_step.max()) for s in STRATS},
        "converged_s": {sig: r.summary()["formation_converged_time"] for sig, r in forms.items()},
        "final_error": {sig: r.summary()["final_vertex_error"] for sig, r in forms.items()},
        "spacing_deviation": dev,
    }
    ctx.tick(1)


# ------------------------------------------------------------------------------------------
# Stability maps


def _radius_grid(kind, sizes, deltas, sigma):
    out = np.empty((deltas.size, sizes.size))
    for j, n in enumerate(sizes):
        c = path_modes(n - 1) if kind == "estimation" else formation_modes(n)
        if sigma == 1:
            out[:, j] = mode_radii(c[None, :], deltas[:, None], 1).max(axis=1)
        else:
            out[:, j] = [mode_radii(c, float(d), 2).max() for d in deltas]
    return out


def stability(ctx):
    sizes = np.arange(2, 61, 2 if ctx.quick else 1)
    deltas = np.logspace(-4, 0.2, 50 if ctx.quick else 140)
    marks = {
        "estimation": [(20, 0.005, "Sec. V-A (n=20)"), (2, 0.1, "experiment"),
                       (3, 0.1, None)],
        "formation": [(20, 0.025, "hexagon"), (2, 0.06, "experiment"), (3, 0.06, None)],
    }
    checks = {}
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(13, 9.5), constrained_layout=True)
        for row, kind in enumerate(("estimation", "formation")):
            for col, sigma in enumerate((1, 2)):
                ax = axes[row, col]
                R = _radius_grid(kind, sizes, deltas, sigma)
                norm = SymLogNorm(linthresh=1e-4, vmin=-0.1, vmax=0.1)
                img = ax.pcolormesh(sizes, deltas, np.clip(1.0 - R, -0.1, 0.1), cmap="RdBu",
                                    norm=norm, shading="nearest")
                ax.contour(sizes, deltas, R, levels=[1.0], colors="k", linewidths=1.5)
                arg = sizes - 1 if kind == "estimation" else sizes
                bound = np.array([paper_bound(int(a), sigma) for a in arg])
                ax.plot(sizes, bound, "--", color="lime", lw=2.2,
                        label=f"paper: Theorem {1 if sigma == 1 else 3}"
                              + (" form" if kind == "formation" else ""))
                if sigma == 2:
                    exact = 1 - np.cos(np.pi / sizes) if kind == "estimation" else \
                        1 - np.cos(np.pi / (2 * sizes))
                    ax.plot(sizes, exact, "k-", lw=0.8, label="exact limit 1 + min c")
                else:
                    ax.axhline(1.0, color="k", lw=0.8, label="exact limit alpha dt = 1")
                for n, d, lab in marks[kind]:
                    ax.plot(n, d, "k*", ms=12)
                    if lab:
                        ax.annotate(lab, (n, d), textcoords="offset points", xytext=(6, 6),
                                    fontsize=9)
                ax.set_yscale("log")
                ax.set_ylim(deltas[0], deltas[-1])
                ax.set_xlabel("robots n" + (" (n' = n - 1 move)" if kind == "estimation"
                                            else " in the chain (vertex last)"))
                ax.set_ylabel(r"$\alpha\,\Delta t$")
                ax.set_title(f"{kind}, sigma = {sigma}: exact stability (black: radius = 1)")
                ax.legend(loc="lower left", fontsize=8)
                fig.colorbar(img, ax=ax, label="margin 1 - spectral radius (red: unstable)")
                # the paper's bound is sufficient: every grid point below it is stable
                below = deltas[:, None] < bound[None, :]
                checks[(kind, sigma)] = {
                    "bound_points": int(below.sum()),
                    "bound_points_unstable": int((below & (R >= 1)).sum()),
                }
    ctx.figures["stability.png"] = figure_png(fig, dpi=100)
    ctx.facts["stability"] = {f"{k}-{s}": v for (k, s), v in checks.items()}
    ctx.tick(1)


# ------------------------------------------------------------------------------------------


class _Ctx:
    def __init__(self, quick, progress):
        self.quick = quick
        self.figures = {}
        self.facts = {"quick": quick}
        self.tick = progress or (lambda n: None)


def work_units(quick: bool, parts=PARTS) -> int:
    """How many progress ticks ``build_report`` will make.

    Examples
    --------
    >>> work_units(quick=True, parts=("fig3", "stability"))
    2
    """
    n_sizes = 5 if quick else 26
    units = {"fig3": 1, "fig4": 2 * math.ceil(n_sizes / 5), "fig5": 1, "hexagon": 3,
             "experiment": 1, "stability": 1}
    return sum(units[p] for p in parts)


def build_report(quick: bool = False, progress=None, parts=PARTS) -> Reproduction:
    """Run the experiments and assemble figures, claims and the document.

    Parameters
    ----------
    quick : bool
        Smaller grids and fewer runs (about half a minute instead of a few minutes).
    progress : callable, optional
        Called with a number of finished work units (``work_units`` in all).
    parts : tuple of str
        Which experiments to run (default: all of ``PARTS``).

    Examples
    --------
    >>> rep = build_report(quick=True, parts=("stability",))
    >>> {c.id: c.verdict for c in rep.claims}["thm1"]
    'agree'
    """
    t0 = time.perf_counter()
    ctx = _Ctx(quick, progress)
    steps = {"fig3": fig3, "fig4": fig4, "fig5": fig5, "hexagon": hexagon,
             "experiment": experiment, "stability": stability}
    for p in PARTS:
        if p in parts:
            t = time.perf_counter()
            steps[p](ctx)
            ctx.facts.setdefault("timings", {})[p] = time.perf_counter() - t
    ctx.facts["elapsed_s"] = time.perf_counter() - t0
    rep = Reproduction(figures=ctx.figures, facts=ctx.facts)
    rep.claims = _claims(ctx.facts)
    rep.document = _document(rep)
    return rep


def _document(rep: Reproduction) -> Document:
    f = rep.facts
    e = f["errata"]
    doc = Document("Reproducing 'Self-organized Polygon Formation Control based on Distributed "
                   "Estimation'")
    mode = "quick (smaller grids, fewer runs)" if f["quick"] else "full"
    doc.para(f"Generated by polyformation {__version__} (`polyform reproduce"
             f"{' --quick' if f['quick'] else ''}`), {mode} run, {f['elapsed_s']:.0f} s. "
             "Every number below was measured by this run; nothing is copied from the paper "
             "except the claims themselves.")
    doc.heading("Claims")
    counts = {v: sum(c.verdict == v for c in rep.claims) for v in ("agree", "partly", "differ")}
    doc.para(f"{counts['agree']} agree, {counts['partly']} partly, {counts['differ']} differ.")
    doc.table(["claim", "source", "measured", "why", "verdict"],
              [[c.claim, c.source, c.measured, c.why, c.verdict] for c in rep.claims],
              classes=[c.verdict for c in rep.claims])
    doc.heading("Errata, with evidence")
    doc.bullets([
        f"**Theorem 4 is misprinted.** The bottom-right block of (I + A_r)^-1 inverts a matrix "
        f"with diagonal {e['schur_diag']:.6f} = 1 + beta and off-diagonal {e['schur_off']:.6f} = "
        f"-(1 + beta)/2 (beta = {e['beta']}), not 1 - beta and (1 - beta)/2. The correct "
        "estimator is n' = (1 + beta) rho / (1 - (1 + beta) rho). The printed one reads a "
        f"20-robot chain as {e['printed_20']:.2f}.",
        f"**The stability bounds are conservative.** At n = 20, Theorem 1 asks alpha dt < "
        f"{e['thm1_bound_20']:.4f}, while sigma = 1 is stable for every alpha dt < 1. Theorem 3 "
        f"asks alpha dt < {e['thm3_bound_20']:.4f}, while the exact limit is "
        f"{e['exact2_20']:.4f}.",
        f"**The proof of Theorem 5 is incomplete.** It uses (A + A_d)^k = A^k + k A^(k-1) A_d, "
        f"but A and A_d do not commute (||[A, A_d]|| = {e['commutator_norm']:.3g}), and the "
        f"identity is off by {e['power_rel_error']:.0%} at k = 10. The formation chain matrix "
        "decouples into modes c_j = cos((2j-1) pi / (2N)), which settles stability exactly.",
        "The compact form of (16) writes the input as b v_{n'+1}(k), while the law uses "
        "v_{n'+1}(k-1) = -v_{n'+1}(k). This only flips the sign of the steady state; the "
        "ratio of magnitudes is the same.",
    ])
    sections = [
        ("fig3_estimates.png", "Fig. 3: estimate over time",
         "A 20-robot chain (19 moving robots, random start in a 20 m square). The estimate "
         "alternates during the transient, because the excitation alternates. The dots mark "
         "where the online stopping rule declared the estimate final. The printed Theorem 4 "
         "settles on a non-integer."),
        ("fig4_convergence.png", "Fig. 4: convergence time against chain size",
         "Convergence time = the first time after which the rounded estimate equals the truth "
         "for good. Left: the paper's protocol (a few runs per size). Right: many runs, median "
         "and 5-95% band, with the online rule's stop time dashed."),
        ("fig5_sensitivity.png", "Fig. 5: sensitivity to the chain size",
         "Left: the exact steady ratio, with the measured final ratios of the Fig. 4 runs. "
         "Right: how much one more robot changes it. This is what decides whether a count can "
         "be resolved at all."),
        ("fig6_hexagon_snapshots.png", "Fig. 6: the 120-robot hexagon (sigma = 1, true counts)",
         "Snapshots at the paper's times and at convergence. The dashed outline is the "
         "target polygon, anchored at s_0."),
        ("fig7_hexagon_errors.png", "Fig. 7: relative position errors of the vertex robots", ""),
        ("fig7b_hexagon_sigma2.png", "The hexagon with sigma = 2",
         "Refused as unstable without --force. The forced run grows at the exact spectral "
         "radius."),
        ("fig8_hexagon_speeds.png", "Fig. 8: vertex robot speeds", ""),
        ("fig9_experiment.png", "Section V-C: the 7-robot experiment",
         "Estimation with both strategies (dt = 1 s, alpha = 0.1), then formation "
         "(dt = 0.2 s, alpha = 0.3) with the paper's r*."),
        ("stability.png", "Stability: the paper's bounds against the exact spectral radius",
         "Colour: exact stability margin 1 - spectral radius (blue stable, red unstable; "
         "symmetric log scale); black contour: radius = 1. Green dashed: the paper's "
         "sufficient bound. Stars: the paper's parameter choices."),
    ]
    for name, title, text in sections:
        if name in rep.figures:
            doc.heading(title)
            if text:
                doc.para(text)
            doc.figure(name, title)
    return doc


def write_reproduction(rep: Reproduction, out_dir) -> list:
    """Write ``report.md``, ``report.html``, ``claims.json`` and the figures (atomically).

    Examples
    --------
    >>> import tempfile
    >>> rep = build_report(quick=True, parts=("stability",))
    >>> sorted(p.name for p in write_reproduction(rep, tempfile.mkdtemp()))
    ['claims.json', 'report.html', 'report.md', 'stability.png']
    """
    import json
    from pathlib import Path

    from ..io.files import atomic_write_bytes

    out = Path(out_dir)
    written = [atomic_write_bytes(out / name, data) for name, data in rep.figures.items()]
    written.append(atomic_write_bytes(out / "report.md", rep.document.markdown().encode()))
    written.append(atomic_write_bytes(out / "report.html",
                                      rep.document.html(rep.figures).encode()))
    written.append(atomic_write_bytes(out / "claims.json",
                                      (json.dumps(rep.claims_json(), indent=2, default=float)
                                       + "\n").encode()))
    return written
