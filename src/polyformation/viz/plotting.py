"""Figures made from result objects (never during stepping). Each function returns a figure.

Examples
--------
>>> from polyformation.sim.simulation import run_scenario
>>> fig = plot_vertex_errors(run_scenario("triangle-7"))
>>> fig.axes[0].get_yscale()
'log'
"""

from __future__ import annotations

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..model.estimators import EVENT_STRATEGIES  # noqa: E402

__all__ = [
    "plot_snapshots",
    "plot_vertex_errors",
    "plot_vertex_speeds",
    "plot_estimates",
    "plot_formation",
    "plot_overview",
    "plot_mission",
]

_STYLE = {"font.size": 11, "axes.titlesize": 12, "axes.labelsize": 11, "legend.fontsize": 9}


def _draw_ring(ax, q, ring, target=None, title=None):
    closed = np.vstack([q, q[:1]])
    ax.plot(closed[:, 0], closed[:, 1], "-", color="0.65", lw=0.8, zorder=1)
    mask = ring.is_vertex
    ax.scatter(q[~mask, 0], q[~mask, 1], s=10, color="tab:blue", zorder=2, label="robots")
    ax.scatter(q[mask, 0], q[mask, 1], s=40, color="tab:red", zorder=3, label="vertex robots")
    ax.scatter(q[ring.anchor, 0], q[ring.anchor, 1], s=90, marker="*", color="black", zorder=4,
               label=f"anchor $s_0$ = {ring.anchor}")
    if target is not None:
        t = np.vstack([target, target[:1]])
        ax.plot(t[:, 0], t[:, 1], "--", color="tab:green", lw=1.2, zorder=0, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)


def _formation_frames(result):
    form = result.formation
    t = result.estimation_time + form.record_steps * form.dt
    return form.record_steps, t


def plot_snapshots(result, times=None, same_scale: bool = False):
    """Formation snapshots, with the target polygon as a dashed outline.

    Parameters
    ----------
    times : sequence of float, optional
        Formation-phase times in seconds. Default: the start, three evenly spaced instants up to
        convergence (or the end), and the end.
    same_scale : bool
        One scale for every panel (the largest one's), so that sizes compare across them;
        by default each panel fits its own frame.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> len(plot_snapshots(run_scenario("triangle-7")).axes)
    5
    """
    form = result.formation
    steps, _ = _formation_frames(result)
    conv = int(form.converged_step())
    last = conv if conv > 0 else form.steps
    if times is None:
        times = [f * last * form.dt for f in (0.0, 0.25, 0.5, 0.75)] + [form.steps * form.dt]
    target = result.target()
    with plt.rc_context(_STYLE):
        fig, axes = plt.subplots(1, len(times), figsize=(3.4 * len(times), 3.8),
                                 constrained_layout=True)
        axes = np.atleast_1d(axes)
        for ax, t in zip(axes, times):
            i = int(np.argmin(np.abs(steps * form.dt - t)))
            label = f"t = {steps[i] * form.dt:.4g} s"
            if conv >= 0 and steps[i] >= conv:
                label += " (formed)"
            _draw_ring(ax, form.positions[i], result.ring, target, title=label)
        if same_scale:
            _one_scale(axes)
        axes[0].legend(loc="best", fontsize=8)
        name = result.scenario.name or "scenario"
        fig.suptitle(f"{name}: formation phase, {form.law_text()} (time from formation start)")
    return fig


def _one_scale(axes) -> None:
    """Give every panel the widest panel's span, each about its own centre."""
    spans = [(ax.get_xlim(), ax.get_ylim()) for ax in axes]
    half = max(max(x[1] - x[0], y[1] - y[0]) for x, y in spans) / 2
    for ax, (x, y) in zip(axes, spans):
        cx, cy = sum(x) / 2, sum(y) / 2
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)


def plot_formation(result, step=-1):
    """One frame of the formation (default: the final state), with the target outline.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> plot_formation(run_scenario("triangle-7")).axes[0].get_xlabel()
    'x [m]'
    """
    form = result.formation
    with plt.rc_context(_STYLE):
        fig, ax = plt.subplots(figsize=(5.5, 5.0), constrained_layout=True)
        t = form.record_steps[step] * form.dt
        _draw_ring(ax, form.positions[step], result.ring, result.target(),
                   title=f"{result.scenario.name or 'scenario'}: t = {t:.4g} s into the formation")
        ax.legend(loc="best", fontsize=8)
    return fig


def plot_vertex_errors(result):
    """``e_i = ||r_i - r*_i||`` over formation time (log scale), with the tolerance.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> len(plot_vertex_errors(run_scenario("triangle-7")).axes[0].lines) >= 3
    True
    """
    form = result.formation
    t = np.arange(form.steps + 1) * form.dt
    with plt.rc_context(_STYLE):
        fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
        ring = result.ring
        for i in range(ring.m):
            a, b = ring.vertices[i], ring.vertices[(i + 1) % ring.m]
            ax.plot(t, np.maximum(form.vertex_errors[:, i], 1e-16), lw=1.2,
                    label=f"$e_{i}$: $s_{i}$={a} to $s_{{{(i + 1) % ring.m}}}$={b}")
        ax.axhline(form.tolerance, color="k", ls=":", lw=1, label=f"tolerance {form.tolerance:g}")
        conv = int(form.converged_step())
        if conv >= 0:
            ax.axvline(conv * form.dt, color="0.4", ls="--", lw=1,
                       label=f"converged at {conv * form.dt:.4g} s")
        ax.set_yscale("log")
        ax.set_xlabel("time since formation start [s]")
        ax.set_ylabel(r"$\|r_i - r_i^*\|$ [m]")
        ax.set_title("Relative position errors between neighbouring vertex robots")
        ax.legend(loc="upper right", ncol=2, fontsize=8)
        ax.grid(True, which="major", alpha=0.3)
    return fig


def plot_vertex_speeds(result):
    """Speed of each vertex robot over formation time.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> len(plot_vertex_speeds(run_scenario("triangle-7")).axes[0].lines)
    3
    """
    form = result.formation
    t = np.arange(form.steps + 1) * form.dt
    with plt.rc_context(_STYLE):
        fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
        for j, s in enumerate(result.ring.vertices):
            ax.plot(t, form.vertex_speeds[:, j], lw=1.2, label=f"$s_{j}$ = robot {s}")
        ax.set_xlabel("time since formation start [s]")
        ax.set_ylabel(r"speed $\|v_{s_j}\|$ [m/s]")
        ax.set_title("Vertex robot speeds")
        ax.legend(loc="upper right", ncol=2, fontsize=8)
        ax.grid(True, alpha=0.3)
    return fig


def plot_estimates(result):
    """Each vertex robot's real-valued estimate of its chain size over time, with the truth and
    the instant its stopping rule declared it final.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> plot_estimates(run_scenario("triangle-7")).axes[0].get_ylabel()
    'estimated chain size'
    """
    est = result.estimation
    if est is None:
        raise ValueError("this run skipped the estimation phase")
    t = np.arange(est.value.shape[0]) * est.dt
    ring = result.ring
    with plt.rc_context(_STYLE):
        fig, ax = plt.subplots(figsize=(8.4, 4), constrained_layout=True)
        for i, size in enumerate(ring.chain_sizes):
            (line,) = ax.plot(t, est.value[:, i], lw=1.2, label=f"chain {i} ({size} robots)")
            ax.axhline(size, color=line.get_color(), ls=":", lw=0.8)
            if est.stopped_step[i] >= 0:
                k = est.stopped_step[i]
                ax.plot(k * est.dt, est.value[k, i], "o", color=line.get_color(), ms=5)
        top = float(np.max(ring.chain_sizes))
        ax.set_ylim(0, 2.0 * top + 1)
        ax.set_xlim(0, 1.03 * max(float(t[-1]), est.dt))
        ax.set_xlabel("time [s]")
        ax.set_ylabel("estimated chain size")
        fires = ("count declared (no estimate before)" if est.strategy in EVENT_STRATEGIES
                 else "stopping rule fires")
        ax.set_title(f"Estimation ({est.strategy}); dots: {fires}")
        # beside the plot, never over the curves
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
                  title="dotted: true size", title_fontsize=8)
        ax.grid(True, alpha=0.3)
    return fig


def plot_overview(result):
    """Final formation, vertex errors, vertex speeds and estimates in one 2 x 2 figure.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> len(plot_overview(run_scenario("triangle-7", skip_estimation=True)).axes)
    4
    """
    form = result.formation
    t = np.arange(form.steps + 1) * form.dt
    ring = result.ring
    with plt.rc_context(_STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(12, 9), constrained_layout=True)
        _draw_ring(axes[0, 0], form.q, ring, result.target(), title="final formation")
        axes[0, 0].legend(loc="best", fontsize=8)
        ax = axes[0, 1]
        ax.semilogy(t, np.maximum(form.vertex_errors, 1e-16), lw=1)
        ax.axhline(form.tolerance, color="k", ls=":", lw=1)
        ax.set_xlabel("time since formation start [s]")
        ax.set_ylabel(r"$\|r_i - r_i^*\|$ [m]")
        ax.set_title("vertex errors")
        ax.grid(alpha=0.3)
        ax = axes[1, 0]
        ax.plot(t, form.vertex_speeds, lw=1)
        ax.set_xlabel("time since formation start [s]")
        ax.set_ylabel("speed [m/s]")
        ax.set_title("vertex robot speeds")
        ax.grid(alpha=0.3)
        ax = axes[1, 1]
        est = result.estimation
        if est is None:
            ax.text(0.5, 0.5, "estimation skipped:\ntrue chain sizes given", ha="center",
                    va="center", transform=ax.transAxes)
            ax.set_axis_off()
        else:
            te = np.arange(est.value.shape[0]) * est.dt
            for i, size in enumerate(ring.chain_sizes):
                (ln,) = ax.plot(te, est.value[:, i], lw=1, label=f"chain {i} ({size})")
                ax.axhline(size, color=ln.get_color(), ls=":", lw=0.8)
            ax.set_ylim(0, 2 * float(ring.chain_sizes.max()) + 1)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("estimated chain size")
            ax.set_title(f"estimation ({est.strategy})")
            ax.legend(fontsize=7, ncol=2)
            ax.grid(alpha=0.3)
        fig.suptitle(result.scenario.name or "scenario")
    return fig


def plot_mission(result):
    """A mission (first run of a batch): its final formation with the target polygon, and the
    largest vertex error over time with the formation's start and every event marked.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> res = run_scenario("triangle-7", perturbations={"max_speed": 0.5})
    >>> [ax.get_title() for ax in plot_mission(res).axes][1]
    'largest vertex error'
    """
    order, verts = result.order, result.vertices
    q = result.q[0]
    with plt.rc_context(_STYLE):
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
        ring_q = q[order]
        closed = np.vstack([ring_q, ring_q[:1]])
        ax0.plot(closed[:, 0], closed[:, 1], "-", color="0.65", lw=0.8, zorder=1)
        others = [r for r in order if r not in set(verts)]
        ax0.scatter(q[others, 0], q[others, 1], s=10, color="tab:blue", zorder=2,
                    label="robots")
        ax0.scatter(q[verts, 0], q[verts, 1], s=40, color="tab:red", zorder=3,
                    label="vertex robots")
        ax0.scatter(q[verts[0], 0], q[verts[0], 1], s=90, marker="*", color="black",
                    zorder=4, label=f"anchor = {verts[0]}")
        joined = [r for r in order if r >= len(result.initial_order)
                  and r not in result.initial_order]
        if joined:
            ax0.scatter(q[joined, 0], q[joined, 1], s=60, facecolors="none",
                        edgecolors="tab:purple", zorder=5, label="joined")
        t = result.target()
        t = np.vstack([t, t[:1]])
        ax0.plot(t[:, 0], t[:, 1], "--", color="tab:green", lw=1.2, zorder=0, label="target")
        ax0.set_aspect("equal", adjustable="datalim")
        ax0.set_xlabel("x [m]")
        ax0.set_ylabel("y [m]")
        ax0.set_title(f"final formation ({len(order)} robots)")
        ax0.legend(loc="best")
        err = result.max_error[:, 0]
        time = np.arange(err.size) * result.dt
        ax1.semilogy(time, np.where(err > 0, err, np.nan), color="tab:red", lw=1.0)
        ax1.axhline(result.tolerance, color="0.4", ls=":", lw=1.0, label="tolerance")
        if result.formation_start is not None:
            ax1.axvline(result.formation_start * result.dt, color="tab:green", lw=1.0,
                        label="first estimates complete")
        for i, ev in enumerate(result.events):
            ax1.axvline(ev["time"], color="tab:purple", ls="--", lw=1.0,
                        label="events" if i == 0 else None)
        ax1.set_xlabel("time [s]")
        ax1.set_ylabel(r"max $\|r_i - r^*_i\|$ [m]")
        ax1.set_title("largest vertex error")
        ax1.legend(loc="best")
    return fig


def figure_png(fig, dpi: int = 110) -> bytes:
    """A figure as PNG bytes (the figure is closed)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


#: Figure files of a run folder and the plotting function behind each.
RUN_FIGURES = {
    "snapshots.png": plot_snapshots,
    "formation.png": plot_formation,
    "vertex_errors.png": plot_vertex_errors,
    "vertex_speeds.png": plot_vertex_speeds,
    "estimates.png": plot_estimates,
}


def run_figures(result) -> dict:
    """The PNG files of a run folder, ``{name: bytes}`` (no estimates figure when the
    estimation was skipped)."""
    return {name: figure_png(func(result)) for name, func in RUN_FIGURES.items()
            if not (name == "estimates.png" and result.estimation is None)}


def mission_figures(result) -> dict:
    """The PNG files of a mission folder."""
    return {"mission.png": figure_png(plot_mission(result))}
