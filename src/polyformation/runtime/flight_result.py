"""A flight's result: the run as the bodies flew it, the log of every setpoint, the kinematic
prediction's log, and the summary and files made from them (``polyform fly``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.summary import CORE, summary_of
from ..model.safety import segment_min_distance
from ..sim.simulation import RunResult
from .body import PHASES

__all__ = ["FlightResult"]


@dataclass
class FlightResult:
    """A flight: the run (the same object as ``polyform run``'s, from the bodies' true
    positions), the log of every setpoint, the kinematic prediction's log, and what was
    flown with what."""

    run: RunResult
    log: dict
    predicted: dict | None
    info: dict = field(default_factory=dict)

    def _airborne(self) -> np.ndarray:
        ph = self.log["phase"]
        return (ph != PHASES.index("ground"))

    def summary(self) -> dict:
        """The JSON object of ``polyform fly --json``."""
        run, log = self.run.summary(), self.log
        est, form = self.run.estimation, self.run.formation
        t, ref, flown = log["t"], log["ref"], log["flown"]
        air = self._airborne()
        track = np.linalg.norm(flown[air, :, :2] - ref[air, :, :2], axis=-1)
        mid = np.isin(log["phase"], [PHASES.index(p) for p in ("hover", "estimation",
                                                              "formation")])
        dz = np.abs(flown[mid, :, 2] - ref[mid, :, 2])
        n = flown.shape[1]
        # one setpoint at a time: all of them at once would hold T n^2 distances
        closest = min(float(segment_min_distance(p, p).min()) for p in flown) if n > 1 else None
        dtk = np.diff(t)
        ok = dtk > 0
        vel = np.diff(flown, axis=0)[ok] / dtk[ok, None, None]
        cmd = np.linalg.norm(log["vel"][:, :, :2], axis=-1)
        core = {k: run[k] for k in CORE if k not in ("kind", "schema")}
        return summary_of("flight", core, **{
            "body": self.info.get("body"),
            "dry_run": bool(self.info.get("dry_run", False)),
            "drones": run["robots"],
            "uris": self.info.get("uris"),
            "estimation_time_s": float(est.steps * est.dt),
            "formation_steps": form.steps,
            "formation_time_s": float(form.steps * form.dt),
            "min_separation_m": closest,
            "max_speed_m_s": float(np.linalg.norm(vel, axis=-1).max()) if vel.size else 0.0,
            "max_commanded_speed_m_s": float(cmd.max()),
            "max_tracking_error_m": float(track.max()) if track.size else 0.0,
            "max_height_error_m": float(dz.max()) if dz.size else 0.0,
            "flight_time_s": float(t[-1]),
            "setpoints": int(len(t) - 1),
            "setpoint_hz": self.info.get("setpoint_hz"),
            "height_m": self.info.get("height"),
            "mocap_noise_m": self.info.get("mocap_noise"),
            "forced": bool(self.info.get("forced", False)),
            "safety_filter": self.info.get("safety"),
            "wall_s": self.info.get("wall_s"),
        })

    def save(self, directory, figures: bool = True) -> Path:
        """The run's folder (``RunResult.save``) plus ``flight.json`` (the summary),
        ``flight.npz`` (the setpoint log and the prediction's), ``setpoints.csv`` and, with
        figures, ``flight.png`` and ``flight.gif``."""
        from ..io.files import write_flight

        out = self.run.save(directory, figures=figures)
        extra = {}
        if figures:
            from ..viz.flight import flight_figure_png, write_flight_animation

            extra["flight.png"] = flight_figure_png(self)
        write_flight(self, directory, extra)
        if figures:
            write_flight_animation(self, Path(directory) / "flight.gif")
        return out
