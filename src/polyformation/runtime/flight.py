"""Fly a scenario on bodies: takeoff, the paper's estimation and formation, hover, landing.

The robots are ``agent.RobotRing``'s ``program.Robot`` objects, one per drone, and the loop is the
paper's ground station: at every instant each robot senses its neighbours' positions from the
bodies, decides its velocity, and the bodies fly the velocities decided at the instant before
(``Body.follow``). The estimation phase ends at the instant the last vertex robot declares its
count final; that instant is then computed again as the formation's first, exactly as the phase
engine does. A flight whose counts are not all final after twice the prediction's instants
(at least 100 more) switches with the latest rounded estimates, marked as not stopped. The
formation ends at the first instant at which, as sensed, every vertex pair is within the
formation's tolerance and no robot commands more than the tolerance per second (or at its
``max_steps``); with the kinematic body that is the phase engine's converged step or a few
instants after it.

Before any takeoff the same loop is run on ``KinematicBody`` (the prediction), and the flight is
refused at the first instant a drone would leave the arena, two drones would come closer than
the safety radius, or a commanded speed would pass the limit (``SafetyError``; ``force=True``
flies anyway). With the kinematic body the flight is ``polyform run`` to rounding.

Examples
--------
>>> res = fly("crazyflie-7")
>>> [c["estimate"] for c in res.summary()["chains"]]
[2, 3, 2]
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import InputError
from ..io.scenario import Scenario, load_scenario
from ..model.registry import Registry, Variant
from ..model.analysis import require_stable, require_stable_on_body
from ..model.formation_laws import FORMATION_LAWS
from ..model.body_model import BodyResponse, Tracking
from ..model.ring import vertex_errors
from ..model.safety import Limits, Violation, check_segment
from ..robot.agent import RobotRing
from .body import Body, BodyError, KinematicBody
from .flight_result import FlightResult
from .flight_safety import Monitor, flight_filter, sensed
from ..sim.simulation import result_from_instants, scenario_checks

__all__ = ["fly", "predict", "FlightResult", "SafetyError", "BODIES", "BACKENDS",
           "flight_settings", "command_overshoot", "law_for_flight"]

#: Bodies ``polyform fly`` can fly.
@dataclass(frozen=True)
class BodyKind(Variant):
    """A kind of body a flight can fly on: ``make(sc, dry_run=, seed=)`` builds one for the
    scenario's drones; ``simulated``: whether its positions are simulated (motion-capture
    noise applies); ``dry_run``: whether it can record what it would send instead.

    Examples
    --------
    >>> BODIES.get("crazyflow").simulated, BODIES.get("cflib").dry_run
    (True, True)
    """

    make: Callable = None
    simulated: bool = True
    dry_run: bool = False
    #: Its closed loop, as the flight's safety filter allows for it: how far a drone goes on
    #: towards its setpoint once its command stops (m), and how far its flown speed passes
    #: its command's (a fraction).
    lag_margin: float = 0.0
    overshoot: float = 0.0
    #: Its closed loop identified from a step and a ramp (``runtime.identify``).
    response: BodyResponse = BodyResponse(0.0, 0.0, math.inf)


def _kinematic(sc: Scenario, *, dry_run: bool, seed: int) -> Body:
    return KinematicBody(sc.robots, sc.flight.setpoint_hz)


def _crazyflow(sc: Scenario, *, dry_run: bool, seed: int) -> Body:
    from .crazyflow_body import CrazyflowBody

    return CrazyflowBody(sc.robots, sc.flight.setpoint_hz, seed=seed)


def _cflib(sc: Scenario, *, dry_run: bool, seed: int) -> Body:
    from .cflib_body import CflibBody, check_uris

    check_uris(sc.flight.uris, sc.robots)
    return CflibBody(sc.flight.uris, sc.flight.setpoint_hz, dry_run=dry_run)


#: A Crazyflie's closed loop as the safety filter allows for it, measured in crazyflow on
#: crossing-8 (drones head on at up to 0.87 m/s; a drone the filter held starts its next path
#: where it is): with a margin of 0.1 m two drones came 0.225 m apart (radius 0.25 m), with
#: 0.2 m the closest were 0.336 m apart; the flown speed never passed 0.961 m/s (the takeoff's
#: overshoot, 0.5 m/s commanded) against the 1 m/s limit, and 10 % is held for overshoot. A
#: real Crazyflie is taken to be the same.
CRAZYFLIE_LAG_MARGIN, CRAZYFLIE_OVERSHOOT = 0.2, 0.1
#: A Crazyflie's closed loop identified in crazyflow (``identify(CrazyflowBody(1))``: a step
#: of 0.5 m/s, one of 1 m/s and a ramp at 1 m/s^2, setpoints at 50 Hz). A real Crazyflie is
#: taken to be the same (not identified on hardware here).
CRAZYFLIE_RESPONSE = BodyResponse(lag_s=0.197, overshoot=0.471, max_accel=5.07, step=1.0,
                                  ramp_error=0.087, tracking=Tracking(4.98, 0.791, 0.15, 1.44))
#: Every body a flight can fly on (``polyform fly --body``).
BODIES: Registry[BodyKind] = Registry("body")
BODIES.register(BodyKind("kinematic", "the paper's integrator: each drone is where its "
                                      "setpoints put it", make=_kinematic))
BODIES.register(BodyKind("crazyflow", "simulated Crazyflie quadrotors (crazyflow physics, the "
                                      "crazyflie extra)", make=_crazyflow,
                         lag_margin=CRAZYFLIE_LAG_MARGIN, overshoot=CRAZYFLIE_OVERSHOOT,
                         response=CRAZYFLIE_RESPONSE))
BODIES.register(BodyKind("cflib", "real Crazyflies through Bitcraze's cflib (--uris), or the "
                                  "packets it would send (--dry-run)", make=_cflib,
                         simulated=False, dry_run=True, lag_margin=CRAZYFLIE_LAG_MARGIN,
                         overshoot=CRAZYFLIE_OVERSHOOT, response=CRAZYFLIE_RESPONSE))
#: The names of ``BODIES`` (the former name of the registry).
BACKENDS = BODIES.names()


class SafetyError(InputError):
    """The predicted flight breaks a limit (one line naming the drone and the instant)."""

    def __init__(self, message: str, violation: Violation, where: dict) -> None:
        super().__init__(message)
        self.violation = violation
        self.where = where


class _Guard:
    """Checks every segment against the limits; the prediction stops at the first breach."""

    def __init__(self, lim: Limits, response: BodyResponse | None = None,
                 filtered: bool = False) -> None:
        self.lim, self.response, self.filtered = lim, response, filtered
        self.v_prev = None

    def __call__(self, p0, p1, v, where: dict) -> None:
        r = self.response
        if r is None:
            bad = check_segment(p0, p1, v, self.lim)
        else:  # the body's tracking allowed for; in the formation a filter keeps its margin
            bad = check_segment(p0, p1, v, self.lim, overshoot=r.overshoot, lag_s=r.lag_s,
                                v_prev=np.zeros_like(v) if self.v_prev is None
                                else self.v_prev,
                                separation=not (self.filtered and where["phase"] ==
                                                "formation"))
        self.v_prev = np.array(v, dtype=float)
        if bad is not None:
            if where.get("instant") is not None:
                when = f"at instant {where['instant']} of the {where['phase']}"
            elif where["phase"] == "ground":
                when = "on the ground before takeoff"
            else:
                when = f"in the {where['phase']}"
            raise SafetyError(f"refused: {bad.describe(self.lim)} {when} "
                              f"(t = {where['t']:.1f} s); --force flies anyway", bad, where)


def flight_settings(sc: Scenario, **given) -> dict:
    """The ``[flight]`` keys with the non-``None`` ones of ``given`` put in (validated like the
    file, so a bad value is one line).

    Examples
    --------
    >>> from polyformation.io.scenario import load_scenario
    >>> flight_settings(load_scenario("crazyflie-7"), height=0.5, arena=None).flight.height
    0.5
    """
    return sc.replace(flight=given)


def law_for_flight(sc: Scenario, law: str | None) -> Scenario:
    """``sc`` flying the formation law ``law`` (``None``: its own): a law other than the
    scenario's flies at its own flight gains (``FormationLaw.flight_gains``) where it has
    them, since the scenario's are for its own law.

    Examples
    --------
    >>> sc = law_for_flight(load_scenario("crazyflie-7"), "fast")
    >>> f = sc.formation
    >>> f.law, f.dt, f.alpha, f.beta
    ('fast', 0.08, 8.0, 0.35)
    """
    if law is None:
        return sc
    chosen = FORMATION_LAWS.get(law)
    if chosen.name == sc.formation.law or chosen.flight_gains is None:
        return sc.replace(formation={"law": chosen.name})
    dt, alpha, beta = chosen.flight_gains
    gains = {"dt": dt, "alpha": alpha, **({} if beta is None else {"beta": beta})}
    return sc.replace(formation={"law": chosen.name, **gains})


def _sense(body: Body, noise: float, rng) -> np.ndarray:
    q = body.position()[:, :2]
    if noise > 0:
        q = q + rng.normal(0.0, noise, q.shape)
    return q


def _estimate_record(swarm: RobotRing):
    ring = swarm.ring
    value, ratio = [], []
    for i in range(ring.m):
        st = swarm.robots[ring.estimator_of(i)].state
        value.append(float(st.last_x[0]))
        ratio.append(float(np.linalg.norm(st.lockin[0])) / swarm.params.exc_norm)
    return value, ratio


def _loop(sc: Scenario, body: Body, *, guard=None, noise: float = 0.0, seed: int = 0,
          progress=None, est_cap: int | None = None, safety=None, speed=None,
          filtered=None):
    """Takeoff, estimation, formation, hover and landing on ``body``. Returns the arrays
    ``result_from_instants`` takes. On any error every drone lands before it is raised.

    ``est_cap``: the ground station ends the estimation at this instant if some vertex robot
    has not declared its count by then (its chain then uses its latest rounded estimate).
    ``safety``: the drones' safety filter in the formation (``flight_safety``), which holds
    their commands under ``speed``; what it did goes into ``filtered`` (a dict: ``acted``,
    ``blocked``)."""
    ring, r_star, e, fl = sc.ring(), sc.desired_r_star(), sc.estimation, sc.flight
    rng = np.random.default_rng(seed)
    n = ring.n
    swarm = RobotRing(ring, sc.initial_positions(), strategy=e.strategy, alpha=e.alpha, dt=e.dt,
                      excitation=e.excitation, safety=safety,
                      max_speed=speed if safety is not None else None)
    zero = np.zeros((n, 3))

    def go(v, duration, phase, instant=None, at=None, which=None):
        if which is not None and which.any():  # these start where they were sensed
            body.ref = body.ref.copy()
            body.ref[which, :2] = at[which]
        p0 = body.ref.copy()
        if guard is not None:
            guard(p0, p0 + v * duration, v, {"phase": phase, "instant": instant,
                                             "t": body.t + duration})
        body.follow(v, duration, phase)

    def up(vxy):
        return np.column_stack([vxy, np.zeros(n)])

    Q, V, value, ratio = [], [], [], []
    body.start(sc.initial_positions())
    if guard is not None:
        guard(body.ref, body.ref, zero, {"phase": "ground", "instant": None, "t": 0.0})
    try:
        go(np.tile([0.0, 0.0, fl.height / fl.takeoff_s], (n, 1)), fl.takeoff_s, "takeoff")
        go(zero, fl.hover_s, "hover")
        K, finals = None, None
        cap = int(e.max_steps) if est_cap is None else min(int(est_cap), int(e.max_steps))
        for k in range(cap + 1):
            q = _sense(body, noise, rng)
            snap = swarm.snapshot()
            v = swarm.instant(q)
            val, rat = _estimate_record(swarm)
            value.append(val), ratio.append(rat)
            if _landing(progress) and not swarm.counted():
                raise BodyError(f"asked to land during the estimation (instant {k}): every "
                                "drone landed")
            if swarm.counted() or k == cap:
                finals = _finals_or_latest(swarm, k)
                swarm.restore(snap)
                K = k
                break
            Q.append(body.truth()[:, :2]), V.append(v)
            _show(progress, "estimation", k, e.dt, Q[-1], body.t)
            go(up(v), e.dt, "estimation", k)
            if progress is not None:
                progress(1)
        counts = np.array([fi["estimate"] if fi else 0 for fi in finals])
        stopped = np.array([fi["instant"] if fi and not fi["forced"] else -1 for fi in finals])
        use = np.where(counts >= 1, counts, ring.chain_sizes)
        swarm.start_formation(r_star, use)
        _formation(sc, body, swarm, lambda: _sense(body, noise, rng), go, safety, K, Q, V,
                   progress)
        go(zero, fl.hover_s, "hover")
        z = body.ref[:, 2]
        go(np.column_stack([np.zeros((n, 2)), -z / fl.land_s]), fl.land_s, "land")
    except BaseException:
        _emergency_land(body, fl)
        raise
    finally:
        body.stop()
        if filtered is not None:
            filtered.update(acted=int(sum(int(r.state.acted[0]) for r in swarm.robots)),
                            blocked=int(sum(int(r.state.blocked[0]) for r in swarm.robots)))
    return (np.array(Q), np.array(V), np.array(value), np.array(ratio), counts, stopped, K)


def _formation(sc: Scenario, body: Body, swarm: RobotRing, sense, go, safety, K: int, Q: list,
               V: list, progress) -> None:
    """The formation phase of ``_loop`` from instant ``K`` (``go`` flies an instant), with
    the safety filter ``safety``; the true positions and the velocities flown go into ``Q``
    and ``V``."""
    ring, r_star, f = sc.ring(), sc.desired_r_star(), sc.formation
    setpoints = FORMATION_LAWS.get(f.law).on_setpoints
    for j in range(int(f.max_steps) + 1):
        q = sense()
        # a law on setpoints: each robot adds to what it senses of a neighbour the tracking
        # error that neighbour reports, its setpoint minus its own position estimate; both
        # come from the same motion-capture measurement, which cancels: the setpoints
        q_law = body.ref[:, :2].copy() if setpoints else q
        err = vertex_errors(ring, q, r_star).max()
        moving = max(float(np.linalg.norm(r.state.V[0])) for r in swarm.robots)
        if (err < f.tolerance and moving < f.tolerance) or j == int(f.max_steps) or \
                _landing(progress):
            Q.append(body.truth()[:, :2])
            V.append(np.array([r.state.V[0] for r in swarm.robots]))
            _show(progress, "formation", j, f.dt, Q[-1], body.t)
            break
        v = swarm.formation_instant(q_law, int(f.sigma), float(f.alpha), float(f.dt), f.law,
                                    float(f.beta or 0.0),
                                    sensed(q, safety) if safety is not None else None)
        Q.append(body.truth()[:, :2]), V.append(v)
        _show(progress, "formation", j, f.dt, Q[-1], body.t)
        # a drone whose command the filter changed starts this instant's path where it is:
        # lagging its path, it would go on after the filter stopped it (the kinematic body
        # is where it was sensed: nothing changes there but the noise)
        go(np.column_stack([v, np.zeros(ring.n)]), f.dt, "formation", K + j, at=q,
           which=swarm.filtered if safety is not None else None)
        if progress is not None:
            progress(1)


def _show(progress, phase: str, k: int, dt: float, q, t: float) -> None:
    """Hand a live view watching the flight (``progress.frame``) the drones at instant ``k``,
    on the flight's clock ``t``."""
    frame = getattr(progress, "frame", None)
    if frame is not None:
        frame(phase, k, dt, q, t=t)


def _landing(progress) -> bool:
    """Whether whoever watches the flight asked it to land (ROS 2 ``land``): the program
    then ends at this instant (an unfinished count with its latest estimate), and the drones
    hover and land."""
    asked = getattr(progress, "stop_requested", None)
    return bool(asked is not None and asked())


def _watched(monitor, progress, body: Body):
    """What watches every setpoint: the flight's ``monitor``, then a live view's
    ``progress.setpoint`` if one watches."""
    shown = getattr(progress, "setpoint", None)
    if shown is None:
        return monitor

    def both(t, phase, flown):
        monitor(t, phase, flown)
        shown(t, phase, body.ref, flown)
    return both


def _finals_or_latest(swarm: RobotRing, k: int) -> list[dict]:
    """Each chain's first final count, or, where its vertex robot has declared none, its
    latest rounded estimate (marked forced)."""
    out = []
    for i, fi in enumerate(swarm.finals()):
        if fi is None:
            x = float(swarm.robots[swarm.ring.estimator_of(i)].state.last_x[0])
            if not np.isfinite(x) or round(x) < 1:
                raise BodyError(f"chain {i} has no count after {k} instants of estimation")
            fi = {"instant": k, "estimate": int(round(x)), "value": x, "forced": True}
        out.append(fi)
    return out


def _emergency_land(body: Body, fl) -> None:
    """Land every drone straight down from where its setpoint is, then stop."""
    body.on_setpoint = None  # (the landing is not watched: it is what a breach leads to)
    try:
        z = np.maximum(body.ref[:, 2], 0.0)
        if np.any(z > 0):
            v = np.column_stack([np.zeros((body.n, 2)), -z / fl.land_s])
            body.follow(v, fl.land_s, "land")
    except BaseException:  # the link may be gone; stopping is all that is left
        pass


def _checked(scenario, force: bool) -> tuple[Scenario, list]:
    sc = load_scenario(scenario)
    if sc.event_list() or sc.perturbations.model().active:
        raise InputError("polyform fly flies the paper's two phases (and the safety filter): "
                         "a scenario with perturbations or events runs with polyform run")
    checks = scenario_checks(sc)
    if not force:
        require_stable(sc.ring(), checks)
    return sc, checks


def _result(sc, checks, body, raw, predicted, info) -> FlightResult:
    Q, V, value, ratio, counts, stopped, K = raw
    run = result_from_instants(sc, sc.ring(), sc.desired_r_star(), checks, Q, V, value, ratio,
                               counts, stopped, K)
    return FlightResult(run=run, log=body.log.arrays(), predicted=predicted, info=info)


def predict(scenario, *, force: bool = False) -> FlightResult:
    """The flight on ``KinematicBody``, checked against the ``[flight]`` limits.

    Raises ``SafetyError`` at the first breach unless ``force``.

    Examples
    --------
    >>> predict("crazyflie-7").summary()["max_tracking_error_m"]
    0.0
    """
    return _predict(*_checked(scenario, force), force)


def _predict(sc: Scenario, checks: list, force: bool, kind: BodyKind | None = None
             ) -> FlightResult:
    """The kinematic prediction of a flight on ``kind``: its filter allows for that body, and
    on a body that lags the checks allow for its identified tracking (``check_segment``)."""
    fl = sc.flight
    body = KinematicBody(sc.robots, fl.setpoint_hz)
    safety, speed = _filter_of(sc, kind)
    lagging = kind is not None and kind.response.lag_s > 0
    guard = None if force else _Guard(Limits(arena=fl.arena, safety_radius=fl.safety_radius,
                                             max_speed=fl.max_speed),
                                      kind.response if lagging else None,
                                      filtered=safety is not None)
    filtered: dict = {}
    raw = _loop(sc, body, guard=guard, safety=safety, speed=speed, filtered=filtered)
    return _result(sc, checks, body, raw, None, {"body": "kinematic",
                                                  "setpoint_hz": fl.setpoint_hz,
                                                  "height": fl.height,
                                                  "safety": _filter_info(safety, filtered)})


def _filter_of(sc: Scenario, kind: BodyKind | None):
    """The flight's safety filter and command speed limit on ``kind`` (``flight_filter``)."""
    kind = kind or BODIES.get("kinematic")
    return flight_filter(sc, kind.lag_margin, command_overshoot(sc, kind))


def command_overshoot(sc: Scenario, kind: BodyKind) -> float:
    """How far the flown speed may pass the commanded one on ``kind`` under the scenario's
    formation law: the body's ``overshoot`` for a law whose command changes little from one
    instant to the next (the paper's), twice its identified step overshoot for a law with
    momentum, whose command may reverse within one instant (a step of twice its size), and
    for a cascade, whose command steps from rest to full speed (its step's overshoot alone
    left no margin: drones flew 1.00 to 1.03 m/s at a 1 m/s limit in 11 of 20 starts).

    Examples
    --------
    >>> sc = load_scenario("crazyflie-7")
    >>> command_overshoot(sc, BODIES.get("crazyflow"))
    0.1
    >>> command_overshoot(sc.replace(formation={"law": "fast"}), BODIES.get("crazyflow"))
    0.942
    """
    law = FORMATION_LAWS.get(sc.formation.law)
    if law.momentum or law.cascade is not None:
        return 2.0 * kind.response.overshoot
    return kind.overshoot


def _filter_info(safety, filtered: dict) -> dict | None:
    """The summary's ``safety_filter``: what the drones kept and what the filter did."""
    if safety is None:
        return None
    return {"radius": safety.radius, "margin": safety.margin, "sensing": safety.sensing,
            **filtered}


def fly(scenario, backend: str = "kinematic", *, force: bool = False, dry_run: bool = False,
        mocap_noise: float = 0.0, seed: int = 0, body: Body | None = None,
        progress=None, **flight) -> FlightResult:
    """Predict, check, then fly ``scenario`` on ``backend`` (``BACKENDS``).

    ``flight``: ``[flight]`` keys to replace (``height``, ``max_speed``, ``arena``,
    ``safety_radius``, ``uris``, ``setpoint_hz``, ...). ``mocap_noise``: std (m) of the noise
    on every sensed position (simulated bodies). ``dry_run`` (cflib): the setpoint stream is
    recorded through cflib's own objects, with the prediction as the drones' positions.
    ``body``: a ready body to fly instead of the backend's.

    Raises
    ------
    InputError : bad input, or ``SafetyError`` when the prediction breaks a limit.
    BodyError : the body could not go on (every drone was landed first).

    Examples
    --------
    >>> res = fly("crazyflie-7", backend="cflib", dry_run=True)
    >>> res.summary()["body"], res.body.stream()[0]["kind"]
    ('cflib', 'full_state')
    >>> fly("crazyflie-7", max_speed=0.2)
    Traceback (most recent call last):
    ...
    polyformation.runtime.flight.SafetyError: refused: drone 0 would be commanded 0.50 m/s (limit 0.2 m/s) in the takeoff (t = 2.0 s); --force flies anyway
    """
    kind = BODIES.get(backend)
    backend = kind.name
    if not (np.isfinite(mocap_noise) and mocap_noise >= 0):
        raise InputError(f"--mocap-noise must be a finite number >= 0, got {mocap_noise}")
    if dry_run and not kind.dry_run:
        with_dry = ", ".join(b.name for b in BODIES if b.dry_run)
        raise InputError(f"--dry-run goes with --body {with_dry}")
    if mocap_noise > 0 and not kind.simulated:
        raise InputError("--mocap-noise is for simulated bodies; a real flight senses real "
                         "positions")
    sc = flight_settings(load_scenario(scenario), **flight)
    sc, checks = _checked(sc, force)
    if not force and kind.response.lag_s > 0:
        require_stable_on_body(sc.ring(), checks, {"estimation": sc.estimation.dt,
                                                   "formation": sc.formation.dt},
                               kind.response, kind.name,
                               setpoints=FORMATION_LAWS.get(sc.formation.law).on_setpoints)
    fl = sc.flight
    if not kind.simulated:  # the radio's addresses, before anything is predicted
        from .cflib_body import check_uris

        check_uris(fl.uris, sc.robots)
    t0 = time.time()
    pred = _predict(sc, checks, force, kind)
    if body is None:
        body = kind.make(sc, dry_run=dry_run, seed=seed)
    info = {"body": backend, "dry_run": dry_run,
            "uris": fl.uris if not kind.simulated else None, "setpoint_hz":
            fl.setpoint_hz, "height": fl.height, "mocap_noise": mocap_noise, "forced": force}
    k_pred = int(pred.run.estimation.steps)
    safety, speed = _filter_of(sc, kind)
    filtered: dict = {}
    monitor = Monitor(fl.safety_radius, None if force else fl.max_speed, fl.arena,
                      pairs=not force)
    body.on_setpoint = _watched(monitor, progress, body)
    if getattr(progress, "waits_for_start", False):  # (ROS 2 ``start``; ``land`` ends it)
        progress.wait_start()
    try:
        raw = _loop(sc, body, noise=mocap_noise, seed=seed, progress=progress,
                    est_cap=max(2 * k_pred, k_pred + 100), safety=safety, speed=speed,
                    filtered=filtered)
    finally:
        body.close()
    info["safety"] = _filter_info(safety, filtered)
    info["wall_s"] = time.time() - t0
    info.update(getattr(body, "describe", lambda: {})())
    res = _result(sc, checks, body, raw, pred.log, info)
    res.body = body
    return res
