"""Figures of a flight: the flown paths against the kinematic prediction, how closely the drones
tracked their setpoints, and an animation from the flight log."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..defaults import FLIGHT_PHASES
from .plotting import _draw_ring, figure_png, plt

__all__ = ["plot_flight", "flight_figure_png", "write_flight_animation"]


def plot_flight(result):
    """Three panels: paths in the plane (flown solid, predicted dashed; arena, start and end),
    horizontal tracking error per drone over time, height over time.

    Examples
    --------
    >>> from polyformation.runtime.flight import fly
    >>> len(plot_flight(fly("crazyflie-7")).axes)
    3
    """
    log, pred = result.log, result.predicted
    run = result.run
    fig = plt.figure(figsize=(12, 5.2))
    ax = fig.add_subplot(1, 2, 1)
    flown = log["flown"]
    air = log["phase"] > 0
    for i in range(flown.shape[1]):
        line, = ax.plot(flown[air, i, 0], flown[air, i, 1], lw=1.0)
        if pred is not None:
            ax.plot(pred["flown"][:, i, 0], pred["flown"][:, i, 1], "--", lw=0.8,
                    color=line.get_color(), alpha=0.6)
    _draw_ring(ax, run.formation.q, run.ring, target=run.target(),
               title=f"{result.info.get('backend')}: flown (solid) and predicted (dashed)")
    arena = run.scenario.flight.arena
    if arena is not None:
        x0, x1, y0, y1 = arena
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="k", lw=1.2, label="arena")
    ax.legend(loc="best", fontsize=7)
    t = log["t"]
    ax2 = fig.add_subplot(2, 2, 2)
    err = np.linalg.norm(log["flown"][:, :, :2] - log["ref"][:, :, :2], axis=-1)
    # the same colour for a drone in every panel, named in the legend beside
    for i, line in enumerate(ax2.plot(t, err * 100, lw=0.7)):
        line.set_label(f"drone {i}" + (" (anchor)" if i == run.ring.anchor else ""))
    ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, title="colour",
               title_fontsize=7)
    ax2.set_ylabel("horizontal tracking\nerror [cm]")
    ax2.set_title("flown against commanded (every setpoint)")
    _phase_marks(ax2, log)
    ax3 = fig.add_subplot(2, 2, 4, sharex=ax2)
    ax3.plot(t, log["flown"][:, :, 2], lw=0.7)
    ax3.plot(t, log["ref"][:, 0, 2], "k--", lw=0.8, label="setpoint")
    ax3.set_ylabel("height [m]")
    ax3.set_xlabel("time [s]")
    ax3.legend(loc="best", fontsize=7)
    _phase_marks(ax3, log)
    fig.tight_layout()
    return fig


def _phase_marks(ax, log) -> None:
    ph, t = log["phase"], log["t"]
    for k in np.flatnonzero(np.diff(ph)) + 1:
        ax.axvline(t[k], color="0.8", lw=0.6, zorder=0)
        ax.text(t[k], 0.98, f" {FLIGHT_PHASES[ph[k]]}", transform=ax.get_xaxis_transform(),
                fontsize=6, va="top", ha="left", rotation=90, color="0.4")


def flight_figure_png(result) -> bytes:
    """``plot_flight`` as PNG bytes.

    Examples
    --------
    >>> from polyformation.runtime.flight import fly
    >>> flight_figure_png(fly("crazyflie-7"))[:4]
    b'\\x89PNG'
    """
    return figure_png(plot_flight(result))


def write_flight_animation(result, path, fps: int = 10, duration: float = 8.0) -> Path:
    """A GIF of the flight at its instants (the run's frames from the bodies' true
    positions).

    Examples
    --------
    >>> import os, tempfile
    >>> from polyformation.runtime.flight import fly
    >>> p = write_flight_animation(fly("crazyflie-7"), os.path.join(tempfile.mkdtemp(), "f.gif"),
    ...                            fps=4, duration=1.0)
    >>> p.read_bytes()[:6]
    b'GIF89a'
    """
    from .animate import write_animation

    return write_animation(result.run, Path(path), fps=fps, duration=duration, size_px=420)
