"""A body's identified closed loop (``runtime.identify``, ``model.lag.BodyResponse``), the
lag-aware refusal of a flight, and the fast law flown on setpoints."""

from __future__ import annotations

import numpy as np
import pytest

from polyformation.errors import UnstableError
from polyformation.io.scenario import load_scenario
from polyformation.model import lag
from polyformation.model.analysis import check_ring, require_stable_on_body
from polyformation.model.body_model import BodyResponse
from polyformation.model.stability import formation_modes
from polyformation.runtime.body import Body, KinematicBody
from polyformation.runtime.flight import (BODIES, SafetyError, command_overshoot, fly,
                                          law_for_flight)
from polyformation.runtime.flight_safety import Monitor
from polyformation.runtime.identify import identify


class LagBody(Body):
    """Each drone's flown velocity follows its setpoint's with a first-order lag ``tau``
    (integrated finely): the model ``model.lag`` analyses."""

    name = "lag"

    def __init__(self, n, hz, tau):
        super().__init__(n, hz)
        self.tau, self.w = tau, np.zeros((n, 3))

    def _setpoint(self, t, pos, vel, phase):
        h = 1.0 / self.hz / 200
        p = self.flown.copy()
        for _ in range(200):
            self.w = self.w + h * (vel - self.w) / self.tau
            p = p + h * self.w
        return p


def test_identify_finds_a_first_order_lag():
    tau = 0.15
    r = identify(LagBody(1, 50.0, tau))
    # a first-order lag falls behind a velocity step by tau times the step, and its speed
    # never passes the command
    assert r.lag_s == pytest.approx(tau, rel=0.02)
    assert r.overshoot == 0.0
    # its largest acceleration in the 1 m/s step (3 s on, 3 s off), as identify measures it:
    # speeds over 40 ms from the exact path, sampled at the setpoints of the step, and their
    # differences 40 ms apart
    t = 0.02 * np.arange(1, 301)
    on = t - tau * (1 - np.exp(-np.minimum(t, 3.0) / tau))
    w3 = 1 - np.exp(-3.0 / tau)
    x = np.where(t <= 3.0, on, on[149] + w3 * tau * (1 - np.exp(-(t - 3.0) / tau)))
    w = (x[2:] - x[:-2]) / 0.04
    assert r.max_accel == pytest.approx(np.abs(np.diff(w[::2])).max() / 0.04, rel=0.01)


def test_the_kinematic_body_has_no_lag():
    r = identify(KinematicBody(1, 50.0))
    assert (r.lag_s, r.overshoot, r.ramp_error) == (0.0, 0.0, 0.0)


def test_the_travel_bound_is_the_fastest_rest_to_rest_profile():
    r = BodyResponse(0.2, 0.4, max_accel=2.0)
    for d, v in [(0.3, 1.0), (2.0, 1.0), (0.5, 0.5)]:
        # the bang-(coast)-bang profile, integrated finely
        h, x, s, t = 1e-4, 0.0, 0.0, 0.0
        while x < d - 1e-12:
            brake = s * s / (2 * r.max_accel) >= d - x
            s = max(0.0, s - r.max_accel * h) if brake else min(v, s + r.max_accel * h)
            x += s * h
            t += h
            if s == 0.0 and brake:
                break
        assert r.travel_bound(d, v) == pytest.approx(t, rel=5e-3), (d, v)


def test_a_gain_the_body_makes_unstable_is_refused_with_its_limit():
    from polyformation.model import body_model

    ring = load_scenario("crazyflie-7").ring()
    checks = check_ring(ring, estimation_sigma=None, estimation_delta=None,
                        formation_sigma=1, formation_delta=0.8)
    assert all(c.stable for c in checks)  # the integrator is stable at 0.8
    lagging = BodyResponse(0.197, 0.0, 5.0)  # a first-order lag
    with pytest.raises(UnstableError) as e:
        require_stable_on_body(ring, checks, {"formation": 0.2}, lagging, "lagging")
    top = lag.max_stable_delta("paper", formation_modes(2), 0.2, 0.197)
    assert f"alpha*dt < {top:.6g}" in str(e.value) and 0.5 < top < 0.6
    cf = BODIES.get("crazyflow").response  # its fitted tracking loop
    with pytest.raises(UnstableError) as e:
        require_stable_on_body(ring, checks, {"formation": 0.2}, cf, "crazyflow")
    top = body_model.max_stable_delta("paper", formation_modes(2), 0.2, cf.tracking)
    assert f"alpha*dt < {top:.6g}" in str(e.value) and "tracking loop" in str(e.value)
    # on setpoints the body is outside the law's loop: nothing refused
    require_stable_on_body(ring, checks, {"formation": 0.2}, cf, "crazyflow", setpoints=True)


def test_fly_refuses_the_gain_before_any_drone_is_built():
    sc = load_scenario("crazyflie-7").replace(formation={"alpha": 4.0})
    fly(sc)  # kinematic: no lag, it flies
    with pytest.raises(UnstableError, match="unstable on the crazyflow body"):
        fly(sc, "crazyflow")


def test_the_fast_law_flies_at_its_own_gains_and_under_a_lower_speed():
    sc = law_for_flight(load_scenario("crazyflie-7"), "fast")
    assert (sc.formation.dt, sc.formation.alpha, sc.formation.beta) == (0.08, 8.0, 0.35)
    kind = BODIES.get("crazyflow")
    assert command_overshoot(sc, kind) == pytest.approx(2 * kind.response.overshoot)
    res = fly(sc)
    s = res.summary()
    assert s["final_vertex_error"] < 0.01 and s["formation_time_s"] < 4.0
    assert law_for_flight(load_scenario("crazyflie-7"), "paper").formation.alpha == 0.3


def test_on_setpoints_a_lagging_body_is_outside_the_laws_loop():
    """The fast law on a body that lags 0.2 s, on setpoints: it forms, in about the
    integrator's time (the lag adds the body's settling)."""
    sc = law_for_flight(load_scenario("crazyflie-7"), "fast")
    kin = fly(sc).summary()
    on = fly(sc, body=LagBody(7, 50.0, 0.2)).summary()
    assert on["final_vertex_error"] < 0.01
    assert on["formation_time_s"] < kin["formation_time_s"] + 1.0


def test_a_speed_at_the_limit_is_within_it():
    m = Monitor(radius=0.25, max_speed=1.0, arena=None)
    for j in range(20):
        m(0.02 * j, "formation", np.array([[0.02 * j, 0.0, 1.0]]))
    assert m.fastest == pytest.approx(1.0)


@pytest.mark.crazyflie
def test_identify_crazyflow_gives_the_stored_response():
    pytest.importorskip("crazyflow")
    from polyformation.runtime.crazyflow_body import CrazyflowBody

    r, stored = identify(CrazyflowBody(1, 50.0)), BODIES.get("crazyflow").response
    for name in ("lag_s", "overshoot", "max_accel", "ramp_error"):
        assert getattr(r, name) == pytest.approx(getattr(stored, name), rel=0.05), name
    for name in ("omega", "zeta", "delay", "feedforward"):
        assert getattr(r.tracking, name) == pytest.approx(getattr(stored.tracking, name),
                                                          rel=0.05), name


@pytest.mark.crazyflie
def test_the_fast_and_cascade_laws_fly_crazyflie_7_four_times_faster_than_the_papers():
    pytest.importorskip("crazyflow")
    paper = fly("crazyflie-7", "crazyflow").summary()
    for law in ("fast", "cascade"):
        got = fly(law_for_flight(load_scenario("crazyflie-7"), law), "crazyflow").summary()
        assert got["formation_law"] == law
        assert got["formation_time_s"] * 4 <= paper["formation_time_s"], law
        assert got["final_vertex_error"] < 0.02 and got["max_speed_m_s"] < 1.0, law
        assert got["min_separation_m"] > 0.25, law


def test_a_cascade_steps_its_command_and_flies_under_the_limit_over_its_overshoot():
    sc = law_for_flight(load_scenario("crazyflie-7"), "cascade")
    assert (sc.formation.dt, sc.formation.alpha) == (0.1, 10.0)  # alpha dt = 1
    kind = BODIES.get("crazyflow")
    assert command_overshoot(sc, kind) == pytest.approx(2 * kind.response.overshoot)
    s = fly(sc).summary()
    assert s["final_vertex_error"] < 1e-9 and s["formation_time_s"] < 3.0


def test_the_preflight_allows_for_the_bodys_tracking():
    from polyformation.model.safety import Limits, check_segment

    lim = Limits(safety_radius=0.25, max_speed=1.0)
    q = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    v = np.array([[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]])  # parallel, 0.5 m apart all along
    assert check_segment(q, q + 0.1 * v, v, lim) is None  # the integrator: fine
    bad = check_segment(q, q + 0.1 * v, v, lim, overshoot=0.47, lag_s=0.2, v_prev=-v)
    # each reversed its command (a step of 1 m/s): each may fall 0.2 m behind its path
    assert bad.kind == "separation" and bad.allowed == pytest.approx(0.4)
    assert check_segment(q, q + 0.1 * v, v, lim, overshoot=0.47, lag_s=0.2, v_prev=-v,
                         separation=False) is None  # (a filter keeps its own margin)
    # the takeoff (0.5 m/s from rest) under a 0.7 m/s limit: commanded within it, but a
    # Crazyflie's 47 % overshoot flies it at about 0.74 m/s
    fly("crazyflie-7", max_speed=0.7)
    with pytest.raises(SafetyError, match=r"would fly about 0\.74 m/s \(commanded 0\.50"):
        fly("crazyflie-7", "crazyflow", max_speed=0.7)
