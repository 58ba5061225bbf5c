"""Safety in flight (``runtime.flight_safety``): every drone's safety filter, on by default, and
the monitor that lands every drone on a breach of what is flown."""

import json

import numpy as np
import pytest

from polyformation.cli import main
from polyformation.io.scenario import load_scenario
from polyformation.runtime.body import BodyError, KinematicBody
from polyformation.runtime.flight import SafetyError, fly, predict
from polyformation.runtime.flight_safety import Monitor, flight_filter, sensed

LAND = 5  # the landing's phase index


def _closest(positions):
    """The closest pair over a trajectory ``(T, n, 2 or 3)``, directly."""
    d = np.linalg.norm(positions[:, :, None] - positions[:, None, :], axis=-1)
    d[:, np.arange(d.shape[1]), np.arange(d.shape[1])] = np.inf
    return float(d.min())


def test_crossing_8_is_refused_without_the_filter_and_flies_with_it():
    sc = load_scenario("crossing-8")
    with pytest.raises(SafetyError) as e:
        predict(sc.replace(flight={"safety_filter": False}))
    assert e.value.violation.kind == "separation" and "apart" in str(e.value)
    res = fly("crossing-8")
    s = res.summary()
    assert s["final_vertex_error"] < sc.formation.tolerance
    # the radius holds at every setpoint flown, computed here from the log
    assert _closest(res.log["flown"]) >= 0.25 * (1 - 1e-9)
    assert s["min_separation_m"] == pytest.approx(_closest(res.log["flown"]))
    assert s["safety_filter"]["acted"] > 0 and s["safety_filter"]["blocked"] == 0
    assert s["max_commanded_speed_m_s"] <= 1.0 * (1 + 1e-9)


def test_a_filter_that_never_acts_changes_nothing():
    on, off = fly("crazyflie-7"), fly("crazyflie-7", safety_filter=False)
    assert on.summary()["safety_filter"]["acted"] == 0 and off.summary()["safety_filter"] is None
    np.testing.assert_array_equal(on.log["flown"], off.log["flown"])
    np.testing.assert_array_equal(on.run.formation.positions, off.run.formation.positions)


def test_the_flight_filter_takes_its_settings_from_the_flight_or_the_safety_table():
    sc = load_scenario("crazyflie-7")
    f, speed = flight_filter(sc, lag_margin=0.2, overshoot=0.1)
    assert (f.radius, f.margin) == (0.25, 0.2) and speed == pytest.approx(1 / 1.1)
    assert f.sensing == pytest.approx(0.25 + 0.2 + 2 * speed * sc.formation.dt)
    # the flight's arena is where a drone may be: its walls are kept at the margin only
    assert f.arena == (-2.25, 2.25, -2.25, 2.25)
    f, _ = flight_filter(sc.replace(flight={"filter_margin": 0.05}), lag_margin=0.2)
    assert f.margin == 0.05
    f, _ = flight_filter(sc.replace(safety={"radius": 0.4, "margin": 0.1}))
    assert (f.radius, f.margin) == (0.4, 0.1)
    rel, count = sensed(np.array([[0.0, 0.0], [0.3, 0.4], [2.0, 0.0]]), f)
    assert count.tolist() == [1, 1, 0] and rel[0, 0].tolist() == [0.3, 0.4]


def test_a_scenario_with_a_safety_table_flies_with_it():
    res = fly(load_scenario("crazyflie-7").replace(safety={"radius": 0.3}))
    assert res.summary()["safety_filter"]["radius"] == 0.3


def test_the_monitor_names_the_drone_and_the_limit():
    m = Monitor(radius=0.25, max_speed=1.0, arena=(-1, 1, -1, 1))
    m(0.0, "hover", np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]))
    with pytest.raises(BodyError, match=r"drones 0 and 1 flew 0\.200 m apart \(safety radius "
                                        r"0\.25 m\) in the formation"):
        m(0.5, "formation", np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]]))
    m = Monitor(radius=0.25, max_speed=1.0, arena=(-1, 1, -1, 1))
    with pytest.raises(BodyError, match="drone 1 flew out of the arena"):
        m(0.0, "formation", np.array([[0.0, 0.0, 1.0], [1.3, 0.0, 1.0]]))
    # the speed is over the last 0.1 s: from 0.01 m at t = 0.02 s to 0.16 m at 0.12 s
    m = Monitor(radius=0.25, max_speed=1.0, arena=None)
    for k in range(5):
        m(0.02 * k, "formation", np.array([[1.0, 0.0, 1.0], [0.0, 0.01 * k, 1.0]]))
    assert m.fastest == pytest.approx(0.5)
    with pytest.raises(BodyError, match=r"drone 1 flew at 1\.50 m/s \(limit 1 m/s\)"):
        m(0.12, "formation", np.array([[1.0, 0.0, 1.0], [0.0, 0.16, 1.0]]))
    # pairs=False (a forced flight): the separation is not watched
    Monitor(0.25, None, None, pairs=False)(0.0, "formation", np.zeros((2, 3)))


class _Drifting(KinematicBody):
    """A body whose drone 3 drifts towards drone 4 in the formation, 2 cm a setpoint."""

    def _setpoint(self, t, pos, vel, phase):
        if phase == "formation":
            self.drift = getattr(self, "drift", 0.0) + 0.02
        out = pos.copy()
        out[3, :2] += getattr(self, "drift", 0.0) * np.array([-0.8, -0.6])
        return out


def test_a_breach_in_flight_lands_every_drone(capsys):
    body = _Drifting(7, 50)
    with pytest.raises(BodyError) as e:
        fly("crazyflie-7", body=body, safety_filter=False)
    assert "drone 3" in str(e.value) and str(e.value).endswith("every drone landed")
    log = body.log.arrays()
    assert log["phase"][-1] == LAND and np.allclose(log["ref"][-1, :, 2], 0.0, atol=1e-12)
    # the landing starts where the breach was, not where the instant began
    first = int(np.flatnonzero(log["phase"] == LAND)[0])
    np.testing.assert_allclose(log["ref"][first, :, :2], log["ref"][first - 1, :, :2])


def test_cli_fly_with_and_without_the_filter(capsys):
    assert main(["fly", "crossing-8", "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["safety_filter"]["radius"] == 0.25 and s["min_separation_m"] >= 0.25 * (1 - 1e-9)
    assert main(["fly", "crossing-8", "--quiet"]) == 0
    assert "safety filter: radius 0.25 m + margin 0 m" in capsys.readouterr().out
    for args, msg in ((["--no-filter"], "would come"), (["--sensing-radius", "0.3"],
                                                       "flight.sensing_radius"),
                      (["--filter-margin", "-1"], "filter_margin")):
        assert main(["fly", "crossing-8", "--quiet", *args]) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1 and "Traceback" not in err, (args, err)


@pytest.mark.crazyflie
@pytest.mark.parametrize("noise", [0.0, 0.003])
def test_crazyflow_flies_crossing_8_with_the_filter(noise):
    pytest.importorskip("crazyflow")
    res = fly("crossing-8", backend="crazyflow", mocap_noise=noise, seed=2)
    s = res.summary()
    assert s["final_vertex_error"] < 0.02
    assert _closest(res.log["flown"]) > 0.25 and s["max_speed_m_s"] < 1.0
    assert s["safety_filter"]["margin"] == 0.2
