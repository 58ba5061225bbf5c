"""Run a whole scenario: stability check, estimation phase, formation phase, one result object.

Examples
--------
>>> res = run_scenario("triangle-7")
>>> [c["estimate"] for c in res.summary()["chains"]]
[2, 3, 2]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import is_mission_folder, phase_kwargs, read_run_folder, write_run
from ..io.scenario import Scenario, load_scenario, scenario_from_dict
from ..io.summary import summary_of
from ..model.analysis import ChainCheck, check_ring, require_stable, stability_report
from ..model.estimators import EVENT_STRATEGIES, strategy_sigma
from ..model.ring import Ring, polygon_corners, vertex_errors
from ..model.registry import Registry, Variant
from ..model.topology import check_events
from .engine import EstimationPhase, first_ok_for_good, run_estimation
from .formation_phase import FormationPhase, run_formation
from .mission import MissionResult, run_mission

__all__ = ["RunResult", "run_scenario", "target_polygon", "load_run", "BACKENDS"]

#: The executors ``run_scenario`` can run a scenario on (``polyform run --backend``).
BACKENDS: Registry[Variant] = Registry("backend")
BACKENDS.register(Variant("auto", "fused where numba is installed and the run is large, "
                                  "else numpy"))
BACKENDS.register(Variant("numpy", "every robot of a batch at once in NumPy arrays (the "
                                   "reference)"))
BACKENDS.register(Variant("fused", "the same robot program compiled with numba (the compiled "
                                   "extra)"))
BACKENDS.register(Variant("per_robot", "one robot's program at a time, each on its own "
                                       "memory (missions only)", aliases=("per-robot",)))


def target_polygon(ring: Ring, r_star: np.ndarray, anchor_position) -> np.ndarray:
    """Where the vertex robots should end: ``q*_{s_0} = q_{s_0}``,
    ``q*_{s_{j+1}} = q*_{s_j} - r*_j``.

    Examples
    --------
    >>> target_polygon(Ring(7, (0, 2, 5)), np.array([[1., -2], [2, 2], [-3, 0]]), [0, 0]).tolist()
    [[0.0, 0.0], [-1.0, 2.0], [-3.0, 0.0]]
    """
    return polygon_corners(r_star, anchor_position)


@dataclass
class RunResult:
    """Everything a scenario run produced; files and figures are made from it.

    Attributes
    ----------
    scenario : the validated scenario.
    ring : its ring.
    r_star : ``(m, 2)`` desired relative positions.
    estimation : the estimation phase, or ``None`` when the true counts were given.
    formation : the formation phase.
    checks : exact stability of every chain in both phases.
    """

    scenario: Scenario
    ring: Ring
    r_star: np.ndarray
    estimation: EstimationPhase | None
    formation: FormationPhase
    checks: list[ChainCheck] = field(default_factory=list)

    @property
    def estimation_time(self) -> float:
        """Duration of the estimation phase in seconds."""
        if self.estimation is None:
            return 0.0
        return self.estimation.steps * self.estimation.dt

    def _est_frames(self) -> slice:
        """Recorded estimation frames before the switch (the switch instant is the formation's
        first frame)."""
        steps = self.estimation.record_steps
        return slice(0, int(np.searchsorted(steps, self.estimation.steps)))

    @property
    def time(self) -> np.ndarray:
        """Time in seconds of every recorded frame (estimation frames first)."""
        parts = []
        if self.estimation is not None:
            parts.append(self.estimation.record_steps[self._est_frames()] * self.estimation.dt)
        parts.append(self.estimation_time + self.formation.record_steps * self.formation.dt)
        return np.concatenate(parts)

    @property
    def phase(self) -> np.ndarray:
        """``"estimation"`` or ``"formation"`` for every recorded frame."""
        parts = []
        if self.estimation is not None:
            n_est = self._est_frames().stop
            parts.append(np.full(n_est, "estimation"))
        parts.append(np.full(self.formation.record_steps.size, "formation"))
        return np.concatenate(parts)

    def _stack(self, name: str) -> np.ndarray:
        parts = []
        if self.estimation is not None:
            parts.append(getattr(self.estimation, name)[self._est_frames()])
        parts.append(getattr(self.formation, name))
        return np.concatenate(parts)

    @property
    def positions(self) -> np.ndarray:
        """Recorded positions ``(T, n, 2)``."""
        return self._stack("positions")

    @property
    def velocities(self) -> np.ndarray:
        """Recorded velocities ``(T, n, 2)``."""
        return self._stack("velocities")

    @property
    def vertex_errors(self) -> np.ndarray:
        """``||r_i - r*_i||`` per formation step and vertex pair, ``(formation steps + 1, m)``."""
        return self.formation.vertex_errors

    @property
    def estimates(self) -> np.ndarray | None:
        """Real-valued chain-size estimates per estimation step, ``(steps + 1, m)``; ``None``
        when the estimation was skipped."""
        return None if self.estimation is None else self.estimation.value

    def plot(self):
        """A 2 x 2 overview figure: final formation, vertex errors, vertex speeds, estimates.

        Examples
        --------
        >>> len(run_scenario("triangle-7").plot().axes)
        4
        """
        from ..viz.plotting import plot_overview

        return plot_overview(self)

    def to_pandas(self):
        """The recorded trajectory as a long ``pandas.DataFrame``: one row per frame and robot,
        columns ``time, phase, robot, role, x, y, vx, vy``.

        Examples
        --------
        >>> df = run_scenario("triangle-7").to_pandas()
        >>> list(df.columns)
        ['time', 'phase', 'robot', 'role', 'x', 'y', 'vx', 'vy']
        """
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("to_pandas() needs pandas: pip install 'polyformation[pandas]'")
        t, ph, pos, vel = self.time, self.phase, self.positions, self.velocities
        n = self.ring.n
        role = np.where(self.ring.is_vertex, "vertex", "robot").astype(object)
        role[self.ring.anchor] = "anchor"
        return pd.DataFrame({
            "time": np.repeat(t, n),
            "phase": np.repeat(ph, n),
            "robot": np.tile(np.arange(n), t.size),
            "role": np.tile(role, t.size),
            "x": pos[..., 0].ravel(),
            "y": pos[..., 1].ravel(),
            "vx": vel[..., 0].ravel(),
            "vy": vel[..., 1].ravel(),
        })

    def save(self, directory, figures: bool = True):
        """Write the run to ``directory`` (see ``io.files.write_run``) with its figures;
        ``load`` reads it back.

        Examples
        --------
        >>> import tempfile
        >>> from polyformation import load
        >>> res = run_scenario("triangle-7")
        >>> d = tempfile.mkdtemp()
        >>> _ = res.save(d, figures=False)
        >>> load(d).summary() == res.summary()
        True
        """
        from ..viz.plotting import run_figures

        return write_run(self, directory, run_figures(self) if figures else None)

    @classmethod
    def load(cls, directory) -> "RunResult":
        """Read a run folder written by ``save`` back into an identical ``RunResult``."""
        meta, z = read_run_folder(directory)
        try:
            sc = scenario_from_dict(meta["scenario"], source=str(Path(directory) / "run.json"))
            form = FormationPhase(**phase_kwargs(FormationPhase, "form", z))
            est = (EstimationPhase(**phase_kwargs(EstimationPhase, "est", z))
                   if "est.strategy" in z else None)
            checks = [ChainCheck(**c) for c in meta.get("checks", [])]
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"cannot read the run in {directory}: {e}") from None
        return cls(scenario=sc, ring=sc.ring(), r_star=sc.desired_r_star(), estimation=est,
                   formation=form, checks=checks)

    def target(self) -> np.ndarray:
        """The desired vertex positions, anchored at the anchor's position."""
        return target_polygon(self.ring, self.r_star, self.formation.q[self.ring.anchor])

    def summary(self) -> dict:
        """The JSON object of ``polyform run --json``."""
        ring, est, form = self.ring, self.estimation, self.formation
        chains = []
        for i, size in enumerate(ring.chain_sizes):
            stopped = None if est is None else int(est.stopped_step[i])
            chains.append({
                "from": ring.vertices[i],
                "to": ring.vertices[(i + 1) % ring.m],
                "robots": int(size),
                "estimate": None if est is None else int(est.estimate[i]),
                "stopped_step": None if stopped is None or stopped < 0 else stopped,
            })
        conv = int(form.converged_step())
        core = {
            "scenario": self.scenario.name,
            "robots": ring.n,
            "vertices": list(ring.vertices),
            "chains": chains,
            "estimation_strategy": None if est is None else est.strategy,
            "estimation_steps": 0 if est is None else int(est.steps),
            "formation_law": str(form.law),
            "formation_gains": form.gains(),
            "formation_converged_step": None if conv < 0 else conv,
            "final_vertex_error": float(form.max_error[-1]),
            "stable": all(c.stable for c in self.checks),
            "backend": {"estimation": None if est is None else est.engine,
                        "formation": form.engine},
        }
        return summary_of(
            "run", core, estimation_complete=True if est is None else bool(est.complete),
            formation_sigma=form.gains().get("sigma"), formation_steps=form.steps,
            formation_converged_time=None if conv < 0 else conv * form.dt,
            final_max_speed=float(form.max_speed[-1]))


def record_frames(every: int, last: int) -> np.ndarray:
    """Every ``every``-th instant up to ``last``, and ``last`` itself."""
    steps = np.arange(0, last + 1, every)
    return steps if steps[-1] == last else np.append(steps, last)


def result_from_instants(sc, ring, r_star, checks, Q, V, value, ratio, estimate, stopped,
                         K: int) -> RunResult:
    """A ``RunResult`` from what robots did at every instant, for executors that step robots
    one instant at a time (robot processes, bodies): positions ``Q`` and the velocities flown
    ``V`` ``(T, n, 2)`` over both phases, the switch at instant ``K``; per chain the measured
    ``value`` and ``ratio`` ``(K + 1, m)``, the count used and the instant it was declared
    final (``-1``: never, the phase was cut)."""
    e, f = sc.estimation, sc.formation
    m = ring.m
    T = len(Q)
    F = T - 1 - K
    every = max(1, f.max_steps // 1500)
    stopped = np.asarray(stopped, dtype=int)
    fe = record_frames(every, K)
    est = EstimationPhase(
        strategy=e.strategy, alpha=float(e.alpha), dt=float(e.dt),
        sigma=strategy_sigma(e.strategy), steps=K, horizon=K, ratio=np.asarray(ratio),
        value=np.asarray(value), estimate=np.asarray(estimate), stopped_step=stopped,
        q=Q[K].copy(), v=V[K].copy(),
        v_old=V[K - 1].copy() if K > 0 else np.zeros_like(V[0]), record_steps=fe,
        positions=Q[fe], velocities=V[fe], complete=bool(np.all(stopped >= 0)) and m > 0)
    s_idx = np.asarray(ring.vertices)
    QF, VF = Q[K:], V[K:]
    err = vertex_errors(ring, QF, r_star)
    speed = np.linalg.norm(VF, axis=-1)
    ff = record_frames(every, F)
    form = FormationPhase(
        sigma=int(f.sigma), alpha=float(f.alpha), dt=float(f.dt), tolerance=float(f.tolerance),
        counts=np.asarray(estimate).copy(), steps=F, vertex_errors=err,
        vertex_speeds=speed[:, s_idx], max_speed=speed.max(axis=1), q=QF[-1].copy(),
        v=VF[-1].copy(), record_steps=ff, positions=QF[ff], velocities=VF[ff],
        converged=first_ok_for_good(err.max(axis=1) < f.tolerance), law=f.law,
        beta=float(f.beta or 0.0))
    return RunResult(scenario=sc, ring=ring, r_star=r_star, estimation=est, formation=form,
                     checks=checks)


def scenario_checks(sc: Scenario, *, ring: Ring | None = None,
                    skip_estimation: bool = False) -> list[ChainCheck]:
    """Exact stability of every chain of ``ring`` (default: the scenario's) under the
    scenario's estimation (unless skipped) and formation law.

    Examples
    --------
    >>> all(c.stable for c in scenario_checks(load_scenario("triangle-7")))
    True
    """
    e, f = sc.estimation, sc.formation
    return check_ring(
        sc.ring() if ring is None else ring,
        estimation_sigma=None if skip_estimation else strategy_sigma(e.strategy),
        estimation_delta=None if skip_estimation else e.alpha * e.dt,
        formation_sigma=f.sigma,
        formation_delta=f.alpha * f.dt,
        formation_law=f.law,
        formation_beta=f.beta or 0.0,
    )


def run_scenario(
    scenario,
    *,
    skip_estimation: bool = False,
    force: bool = False,
    record_every: int | None = None,
    progress=None,
    perturbations: dict | None = None,
    stop_when_formed: bool = True,
    backend: str = "auto",
):
    """Run a scenario (built-in name, TOML path, dict or ``Scenario``).

    A scenario with perturbations or events runs on the mission engine (``mission``) and
    returns a ``MissionResult``; otherwise the phase engine runs and this returns a
    ``RunResult``.

    Parameters
    ----------
    skip_estimation : bool
        Give the vertex robots the true chain sizes (the paper's formation simulation).
    force : bool
        Run even if the exact analysis says some chain is unstable.
    record_every : int, optional
        Keep every k-th state in the trajectory (default: about 2000 frames in all).
    progress : callable, optional
        Called with a number of steps done, now and then.
    perturbations : dict, optional
        Keys of ``[perturbations]`` that replace the scenario's.
    stop_when_formed : bool
        A mission ends once it is within tolerance after its last event (``False``: it runs
        the formation's ``max_steps``).
    backend : str
        The executor (``BACKENDS``): ``numpy``, ``fused`` (numba), ``per_robot`` (a mission,
        one robot's program at a time) or ``auto``; the summary's ``backend`` names the one
        that ran.

    Raises
    ------
    UnstableError
        If some chain is unstable in either phase and ``force`` is false.

    Examples
    --------
    >>> res = run_scenario("triangle-7", skip_estimation=True)
    >>> res.summary()["chains"][0]["estimate"] is None
    True
    """
    sc: Scenario = load_scenario(scenario)
    backend = BACKENDS.canonical(backend)
    if backend == "per_robot" and not sc.is_mission:
        raise InputError("the per_robot backend runs missions (perturbations or events); "
                         "this scenario has none: use numpy or fused")
    if perturbations:
        sc = sc.with_perturbations(perturbations)
    ring = sc.ring()
    r_star = sc.desired_r_star()
    checks = scenario_checks(sc, skip_estimation=skip_estimation)
    if not force:
        require_stable(ring, checks)
    q0 = sc.initial_positions()
    if sc.is_mission:
        return _mission(sc, ring, r_star, q0, checks, skip_estimation, force, record_every,
                        progress, stop_when_formed, backend)
    return _phases(sc, ring, r_star, q0, checks, skip_estimation, record_every, progress,
                   backend)


def expected_steps(sc: Scenario, skip_estimation: bool = False) -> tuple[int, int]:
    """About how many instants a run of ``sc`` takes, for a progress display: the estimation
    (twice the slowest chain's predicted steps, ``stability_report``, within the step cap; the
    event strategies' ``8 n``) and the formation's ``max_steps``.

    Examples
    --------
    >>> sc = load_scenario("triangle-7")
    >>> est, form = expected_steps(sc)
    >>> 0 < est <= sc.estimation.max_steps, form == sc.formation.max_steps
    (True, True)
    """
    e, f = sc.estimation, sc.formation
    if skip_estimation:
        return 0, int(f.max_steps)
    sizes = [int(x) for x in sc.ring().chain_sizes]
    if e.strategy in EVENT_STRATEGIES:
        guess = 8 * max(sizes) + 8
    else:
        try:
            rep = stability_report("estimation", max(max(sizes), 2), e.alpha, e.dt,
                                   strategy_sigma(e.strategy))
            guess = e.max_steps if rep.predicted_steps is None else 2 * rep.predicted_steps
        except (OverflowError, ValueError):  # chains past what the formulas reach
            guess = e.max_steps
    return int(min(e.max_steps, guess)), int(f.max_steps)


def _phases(sc, ring, r_star, q0, checks, skip_estimation, record_every, progress,
            backend="auto"):
    """The paper's two phases, one after the other, on the phase engine."""
    e, f = sc.estimation, sc.formation
    if record_every is None:
        record_every = max(1, f.max_steps // 1500)
    with np.errstate(over="ignore", invalid="ignore"):
        if skip_estimation:
            est = None
            counts = ring.chain_sizes
            q, v, v_old = q0, None, None
        else:
            est = run_estimation(ring, q0, strategy=e.strategy, alpha=e.alpha, dt=e.dt,
                                 excitation=e.excitation,
                                 max_steps=e.max_steps, record_every=record_every,
                                 progress=progress, engine=backend)
            counts = est.estimate.copy()
            set_total = getattr(progress, "set_total", None)
            if set_total is not None:  # now the run's length is known
                set_total(int(est.horizon) + int(f.max_steps))
            bad = counts < 1
            counts[bad] = ring.chain_sizes[bad]  # pragma: no cover - only for diverged runs
            q, v, v_old = est.q, est.v, est.v_old
        form = run_formation(ring, r_star, counts, q, v, v_old, sigma=f.sigma, alpha=f.alpha,
                             dt=f.dt, max_steps=f.max_steps, tolerance=f.tolerance,
                             record_every=record_every, progress=progress, law=f.law,
                             beta=f.beta or 0.0, engine=backend)
    return RunResult(scenario=sc, ring=ring, r_star=r_star, estimation=est, formation=form,
                     checks=checks)


def _mission(sc: Scenario, ring, r_star, q0, checks, skip_estimation, force, record_every,
             progress, stop_when_formed=True, backend="auto"):
    """A scenario with perturbations or events, on the mission engine."""

    e, f = sc.estimation, sc.formation
    stable = [all(c.stable for c in checks)]

    def check(r):
        later = scenario_checks(sc, ring=r)
        stable[0] &= all(c.stable for c in later)
        if not force:
            require_stable(r, later)

    events = sc.event_list()
    check_events(ring, r_star, events, checks=check)
    with np.errstate(over="ignore", invalid="ignore"):
        res = run_mission(ring, r_star, q0, estimation=e, formation=f,
                          perturbations=sc.perturbations.model(), events=events,
                          excitation=e.excitation,
                          counts=ring.chain_sizes if skip_estimation else None,
                          record_every=record_every, progress=progress,
                          stop_when_formed=stop_when_formed, per_robot=backend == "per_robot",
                          backend="auto" if backend == "per_robot" else backend,
                          safety=sc.safety_model())
    res.name = sc.name
    res.stable = stable[0]
    return res


def load_run(directory):
    """Read a run or mission folder written by ``save`` back into its result object
    (``RunResult`` or ``MissionResult``).

    Examples
    --------
    >>> import tempfile
    >>> res = run_scenario("triangle-7")
    >>> d = tempfile.mkdtemp()
    >>> _ = res.save(d, figures=False)
    >>> again = load_run(d)
    >>> bool((again.positions == res.positions).all()), again.summary() == res.summary()
    (True, True)
    """
    if is_mission_folder(directory):
        return MissionResult.load(directory)
    return RunResult.load(directory)
