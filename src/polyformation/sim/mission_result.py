"""What a mission produced (``sim.mission``'s engine, or a swarm's robots read back by
``runtime.swarm_result``): ``MissionResult``, its summary (``io.summary``, kind ``mission``),
its figures, and its folder written and read back."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..io.files import read_mission_folder, unpack_topologies, write_mission
from ..io.summary import summary_of
from ..model.perturb import Perturbations
from ..model.ring import polygon_corners
from ..model.topology import chains_of

__all__ = ["MissionResult"]


@dataclass
class MissionResult:
    """Everything a mission produced (leading batch axis ``B`` on the arrays; ``B = 1`` for a
    single run).

    Attributes
    ----------
    dt : the clock's sampling interval [s].
    steps : instants simulated after instant 0.
    formation_start : int or None
        Instant at which the last vertex robot of the first round finished its estimate (event
        steps count from here); ``None`` if some never did.
    events : list of dict
        Every event as applied: its step, instant, time, what it was and what changed.
    estimates : list of dict
        Every estimate a vertex robot made: run, chain (from, to), true size at that time,
        estimate, real value, started and stopped instants, trigger, ``forced`` when the step
        cap ended it.
    max_error : array ``(steps + 1, B)`` (or ``(1, B)`` without history)
        ``max_j ||r_j - r*_j||`` for the vertex robots and ``r*`` of each instant.
    converged : int array ``(B,)``
        First instant from which ``max_error`` stays below ``tolerance`` to the end (``-1``).
    q, v : final state ``(B, capacity, 2)`` (NaN for robots not in the ring).
    record_steps, positions : recorded frames ``(F,)`` and ``(F, B, capacity, 2)`` (NaN for
        robots not in the ring at that frame).
    order, vertices : the final ring order and vertex robots (ids).
    """

    dt: float
    steps: int
    formation_start: int | None
    tolerance: float
    perturbations: Perturbations
    events: list
    estimates: list
    max_error: np.ndarray
    converged: np.ndarray
    q: np.ndarray
    v: np.ndarray
    record_steps: np.ndarray
    positions: np.ndarray
    order: list
    vertices: list
    r_star: np.ndarray
    initial_order: list = field(default_factory=list)
    initial_vertices: list = field(default_factory=list)
    name: str | None = None
    stable: bool = True
    topologies: list = field(default_factory=list)
    frame_topology: np.ndarray | None = None
    frame_counting: np.ndarray | None = None
    gains: dict | None = None
    #: The executor that ran it: ``numpy``, ``per_robot``, ``fused`` (the mission engine's
    #: backends), ``robot-processes`` or ``robot-threads`` (``polyform swarm``).
    backend: str | None = None
    #: The counting strategy.
    strategy: str | None = None
    #: What the safety filter did (``radius``, ``sensing``, ``margin``, each run's
    #: ``closest`` pair, the robot-instants it ``acted`` and was ``blocked``, the robots it
    #: ``held_up`` at the end: a jam), or None.
    safety: dict | None = None

    @property
    def time(self) -> np.ndarray:
        """Time [s] of every recorded frame."""
        return self.record_steps * self.dt

    @property
    def phase(self) -> np.ndarray:
        """Per frame: ``"estimation"`` before the first estimates are complete, then
        ``"formation"``, or ``"re-counting"`` while some chain counts itself again."""
        start = np.inf if self.formation_start is None else self.formation_start
        out = np.where(self.record_steps < start, "estimation", "formation").astype(object)
        out[(self.record_steps >= start) & self.frame_counting] = "re-counting"
        return out.astype(str)

    def frame_ring(self, k: int) -> dict:
        """The ring at recorded frame ``k``: ``order``, ``vertices`` and ``r_star``."""
        return self.topologies[int(self.frame_topology[k])]

    def frame_target(self, k: int, run: int = 0) -> np.ndarray:
        """The polygon the vertex robots aim at in frame ``k``, anchored at the anchor."""
        ring = self.frame_ring(k)
        return polygon_corners(ring["r_star"], self.positions[k, run, ring["vertices"][0]])

    def target(self) -> np.ndarray:
        """The final vertex robots' desired positions, anchored at the final anchor (run 0)."""
        return polygon_corners(self.r_star, self.q[0, self.vertices[0]])

    @property
    def batch_size(self) -> int:
        return self.q.shape[0]

    @property
    def final_error(self) -> float | np.ndarray:
        """Final ``max_error`` (a float for a single run)."""
        e = self.max_error[-1]
        return float(e[0]) if e.size == 1 else e

    def recovery(self) -> list[dict]:
        """For each event: the first instant after it from which the error stays below the
        tolerance up to the next event (or the end), and the time that took."""
        out = []
        if self.max_error.shape[0] != self.steps + 1:
            return out
        instants = [e["instant"] for e in self.events]
        for ev in self.events:
            until = min([i for i in instants if i > ev["instant"]] + [self.steps + 1])
            seg = self.max_error[ev["instant"]:until, 0] < self.tolerance
            bad = np.flatnonzero(~seg)
            first = 0 if bad.size == 0 else int(bad[-1]) + 1
            ok = first < seg.size
            out.append({"event": ev["what"], "instant": ev["instant"],
                        "recovered_instant": ev["instant"] + first if ok else None,
                        "recovery_time": first * self.dt if ok else None})
        return out

    def chains(self, run: int = 0) -> list[dict]:
        """The final ring's chains as ``polyform run`` lists them: from, to, robots (now), the
        last estimate made of that chain and the instant it stopped (``None`` if never
        counted)."""
        out = []
        for u, v, size in chains_of(self.order, self.vertices):
            last = [e for e in self.estimates if e["run"] == run and e["chain"] == [u, v]]
            out.append({"from": u, "to": v, "robots": int(size),
                        "estimate": last[-1]["estimate"] if last else None,
                        "stopped_step": last[-1]["stopped"] if last else None})
        return out

    def summary(self) -> dict:
        """The JSON object of ``polyform run --json`` for a mission (first run of a batch)."""
        conv = int(self.converged[0])
        start = self.formation_start
        core = {
            "scenario": self.name,
            "robots": len(self.order),
            "vertices": [int(v) for v in self.vertices],
            "chains": self.chains(),
            "estimation_strategy": self.strategy,
            "estimation_steps": start,
            "formation_law": None if self.gains is None else self.gains["law"],
            "formation_gains": self.gains,
            "formation_converged_step": (None if conv < 0 or start is None
                                         else max(conv - start, 0)),
            "final_vertex_error": float(self.max_error[-1, 0]),
            "stable": self.stable,
            "backend": {"estimation": self.backend, "formation": self.backend},
        }
        return summary_of("mission", core, **{
            "mission": True,
            "initial_robots": len(self.initial_order),
            "initial_vertices": [int(v) for v in self.initial_vertices],
            "perturbations": self.perturbations.to_dict(),
            "dt": self.dt,
            "steps": self.steps,
            "formation_start": self.formation_start,
            "events": self.events,
            "estimates": [e for e in self.estimates if e["run"] == 0],
            "recovery": self.recovery(),
            "converged_instant": None if conv < 0 else conv,
            "tolerance": self.tolerance,
            "safety": None if self.safety is None else {
                **{k: self.safety[k] for k in ("radius", "sensing", "margin", "acted",
                                              "blocked", "held_up")},
                "closest": self.safety["closest"][0]},
        })

    def plot(self):
        """Final formation and the vertex error over time, events marked.

        Examples
        --------
        >>> from polyformation.sim.simulation import run_scenario
        >>> len(run_scenario("triangle-7", perturbations={"noise_position": 1e-3}).plot().axes)
        2
        """
        from ..viz.plotting import plot_mission

        return plot_mission(self)

    def save(self, directory, figures: bool = True):
        """Write the mission to ``directory`` (``io.files.write_mission``) with its figure,
        every file atomically."""
        from ..viz.plotting import mission_figures

        return write_mission(self, directory, mission_figures(self) if figures else None)

    @classmethod
    def load(cls, directory) -> "MissionResult":
        """Read a mission folder written by ``save`` back.

        Examples
        --------
        >>> import tempfile
        >>> from polyformation.sim.simulation import run_scenario
        >>> res = run_scenario("triangle-7", perturbations={"noise_velocity": 1e-4})
        >>> d = tempfile.mkdtemp()
        >>> _ = res.save(d, figures=False)
        >>> again = MissionResult.load(d)
        >>> bool((again.q == res.q).all()), again.summary() == res.summary()
        (True, True)
        """
        meta, z = read_mission_folder(directory)
        try:
            p = dict(meta["perturbations"])
            p["crashes"] = tuple(p.get("crashes", ()))
            return cls(
                dt=meta["dt"], steps=meta["steps"], formation_start=meta["formation_start"],
                tolerance=meta["tolerance"], perturbations=Perturbations(**p),
                events=meta["events"], estimates=meta["estimates"], max_error=z["max_error"],
                converged=z["converged"], q=z["q"], v=z["v"], record_steps=z["steps"],
                positions=z["positions"], order=z["order"].tolist(),
                vertices=z["vertices"].tolist(), r_star=z["r_star"],
                initial_order=z["initial_order"].tolist(),
                initial_vertices=meta["initial_vertices"], name=meta["scenario"],
                stable=meta["stable"], topologies=unpack_topologies(z),
                frame_topology=z["frame_topology"], frame_counting=z["frame_counting"],
                gains=meta.get("formation_gains"), backend=_executor(meta.get("backend")),
                strategy=meta.get("estimation_strategy"))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"cannot read the mission in {directory}: {e}") from None


def _executor(backend):
    """A saved summary's backend as ``MissionResult.backend`` holds it (a folder written
    before the summary named each phase's executor holds the name alone)."""
    return backend.get("formation") if isinstance(backend, dict) else backend
