"""Flights: the kinematic body equals the phase engine, safety refusals, cflib's packets."""

import json

import numpy as np
import pytest

from polyformation.cli import main
from polyformation.errors import InputError
from polyformation.model.safety import Limits, check_segment, segment_min_distance
from polyformation.runtime.body import Body, BodyError, KinematicBody
from polyformation.runtime.cflib_body import check_uris, decode_setpoint
from polyformation.runtime.flight import SafetyError, fly, predict
from polyformation.sim.simulation import run_scenario


@pytest.mark.parametrize("strategy", ["latest", "echo", "token"])
def test_kinematic_flight_is_the_phase_engine(strategy):
    sc = {**_builtin("crazyflie-7"), "estimation": {**_builtin("crazyflie-7")["estimation"],
                                                    "strategy": strategy}}
    res = fly(sc)
    ref = run_scenario(sc, record_every=1)
    est, form = res.run.estimation, res.run.formation
    assert est.steps == ref.estimation.steps
    np.testing.assert_array_equal(est.estimate, ref.estimation.estimate)
    np.testing.assert_array_equal(est.stopped_step, ref.estimation.stopped_step)
    np.testing.assert_allclose(est.positions, ref.estimation.positions[:est.steps + 1],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.velocities, ref.estimation.velocities[:est.steps + 1],
                               rtol=0, atol=1e-12)
    ok = np.isfinite(ref.estimation.value[:est.steps + 1])
    np.testing.assert_allclose(est.value[ok], ref.estimation.value[:est.steps + 1][ok],
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(form.positions, ref.formation.positions[:form.steps + 1],
                               rtol=0, atol=1e-12)
    # the ground station ends the formation at the engine's converged step (no rewind)
    assert form.steps == ref.formation.converged_step()
    s = res.summary()
    assert [c["estimate"] for c in s["chains"]] == [2, 3, 2]
    assert s["max_tracking_error_m"] == 0.0 and s["final_vertex_error"] < 0.01
    assert s["flight_time_s"] == pytest.approx(2 + 2 + s["estimation_time_s"]
                                               + s["formation_time_s"] + 2 + 2)


def test_every_setpoint_lies_on_the_commanded_path():
    res = fly("crazyflie-7", setpoint_hz=10)
    log = res.log
    assert np.allclose(np.diff(log["t"]), 0.1)
    # between setpoints the reference moves by the velocity fed forward
    step = np.diff(log["ref"], axis=0)
    np.testing.assert_allclose(step, log["vel"][1:] * 0.1, atol=1e-9)
    assert log["ref"][-1, :, 2].max() == pytest.approx(0.0, abs=1e-12)  # landed


def test_hexagon_is_refused_in_a_4m_room():
    with pytest.raises(SafetyError) as e:
        fly("hexagon-120", arena=[-2, 2, -2, 2])
    assert e.value.violation.kind == "arena"
    assert "--force" in str(e.value)


@pytest.mark.slow
def test_hexagon_sweeps_far_out_even_from_inside_the_room(tmp_path):
    # start the 120 robots inside the room: the paper's law still leaves it, and the refusal
    # names a drone and an instant of a phase
    pos = np.random.default_rng(0).uniform(-1.9, 1.9, (120, 2)).tolist()
    sc = {"robots": 120, "vertices": [1, 21, 41, 61, 81, 101],
          "r_star": [[-0.4, -0.8], [-0.8, 0], [-0.4, 0.8], [0.4, 0.8], [0.8, 0], [0.4, -0.8]],
          "estimation": {"alpha": 0.5, "dt": 0.01}, "formation": {"dt": 0.05, "alpha": 0.5},
          "initial": {"positions": pos},
          "flight": {"arena": [-2, 2, -2, 2], "safety_radius": 1e-9, "max_speed": 1000}}
    with pytest.raises(SafetyError) as e:
        predict(sc)
    v = e.value
    assert v.violation.kind == "arena" and v.where["instant"] is not None
    assert v.where["phase"] in ("estimation", "formation")


def test_separation_and_speed_refusals_name_drone_and_instant():
    with pytest.raises(SafetyError, match=r"drones 1 and 3 would come 0\.\d+ m apart .* "
                                          r"at instant \d+ of the estimation"):
        fly("crazyflie-7", safety_radius=0.8)
    with pytest.raises(SafetyError, match=r"commanded 0\.\d\d m/s \(limit 0\.2 m/s\) at "
                                          r"instant \d+ of the estimation"):
        fly("crazyflie-7", max_speed=0.2, takeoff_s=10.0)
    res = fly("crazyflie-7", max_speed=0.2, takeoff_s=10.0, force=True)
    assert res.summary()["forced"] and res.summary()["max_commanded_speed_m_s"] > 0.2


def test_segment_distance_matches_sampling():
    rng = np.random.default_rng(3)
    for _ in range(50):
        p0, p1 = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        d = segment_min_distance(p0, p1)
        t = np.linspace(0, 1, 20001)[:, None, None]
        path = p0 + t * (p1 - p0)
        for i in range(4):
            for j in range(i + 1, 4):
                sampled = np.linalg.norm(path[:, i] - path[:, j], axis=-1).min()
                assert d[i, j] <= sampled + 1e-12
                assert d[i, j] == pytest.approx(sampled, abs=1e-6)


def test_check_segment_order_and_none():
    lim = Limits(arena=(-1, 1, -1, 1), safety_radius=0.1, max_speed=1.0)
    p = np.array([[0.0, 0, 1], [0.5, 0, 1]])
    assert check_segment(p, p, np.zeros((2, 3)), lim) is None
    assert check_segment(p, p + [0.6, 0, 0], np.full((2, 3), 0.1), lim).kind == "arena"
    assert check_segment(p, p, np.array([[2.0, 0, 0], [0, 0, 0]]), lim).drone == 0


@pytest.mark.parametrize("uris,msg", [
    (None, "needs one URI per drone"),
    (["radio://0/80/2M/E7E7E7E7E7"] * 2, "also drone 0"),
    (["radio://0/80/2M/E7E7E7E7E7", "radio://0/200/2M/E7E7E7E7E8"], "channel 200"),
    (["radio://0/80/3M/E7E7E7E7E7", "usb://0"], "not a Crazyflie URI"),
    (["usb://0"], "2 drones but 1 URI"),
])
def test_bad_uris(uris, msg):
    with pytest.raises(InputError, match=msg):
        check_uris(uris, 2)


def test_good_uris():
    check_uris(["radio://0/80/2M/E7E7E7E7E7", "radio://1/10/250K", "usb://0",
                "radio://*/80/2M/E7E7E7E7E9?rate_limit=100"], 4)


def test_dry_run_stream_goes_through_cflib():
    pytest.importorskip("cflib")
    res = fly("crazyflie-7", backend="cflib", dry_run=True, setpoint_hz=20)
    rows = res.body.stream()
    log = res.log
    n = 7
    setpoints = [r for r in rows if r["kind"] == "full_state"]
    assert len(setpoints) == (len(log["t"]) - 1) * n
    assert [r["kind"] for r in rows[-2 * n:]].count("stop") == n
    assert all(r["port"] == 7 for r in rows)  # CRTP's generic commander port
    times = np.array([r["t"] for r in setpoints])
    assert np.all(np.diff(times) >= 0)
    by_t = {round(t, 9): j for j, t in enumerate(log["t"])}
    for r in setpoints[::37]:
        j = by_t[round(r["t"], 9)]
        # cflib sends millimetres as 16-bit integers: each number within 1 mm
        np.testing.assert_allclose(r["pos"], log["ref"][j, r["drone"]], atol=1e-3)
        np.testing.assert_allclose(r["vel"], log["vel"][j, r["drone"]], atol=1e-3)
    assert decode_setpoint(bytes.fromhex(setpoints[0]["data"]))["type"] == 6
    # the stream is the prediction: the same as the kinematic flight
    np.testing.assert_array_equal(res.log["ref"], fly("crazyflie-7", setpoint_hz=20).log["ref"])


class _Failing(KinematicBody):
    error = BodyError("lost the link to radio://0/80/2M/E7E7E7E703")

    def _setpoint(self, t, pos, vel, phase):
        if phase == "formation" and not getattr(self, "failed", False):
            self.failed = True
            raise self.error
        return pos

    def stop(self):
        self.stopped = True


@pytest.mark.parametrize("error", [BodyError("lost the link"), KeyboardInterrupt()])
def test_an_error_in_flight_lands_every_drone(error):
    body = _Failing(7, 50)
    body.error = error
    with pytest.raises(type(error)):
        fly("crazyflie-7", body=body)
    assert body.stopped
    log = body.log.arrays()
    assert log["phase"][-1] == 5  # landing
    assert np.all(log["ref"][-1, :, 2] == pytest.approx(0.0, abs=1e-12))
    assert np.all(np.diff(log["ref"][log["phase"] == 5][:, :, 2], axis=0) <= 1e-12)


def test_cli_fly(tmp_path, capsys):
    out = tmp_path / "flight"
    assert main(["fly", "crazyflie-7", "--body", "cflib", "--dry-run", "--out", str(out),
                 "--json", "--setpoint-hz", "5"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    for key in ("body", "backend", "drones", "chains", "estimation_time_s", "formation_time_s",
                "final_vertex_error", "min_separation_m", "max_speed_m_s",
                "max_tracking_error_m", "flight_time_s"):
        assert key in s
    assert s["body"] == "cflib" and s["dry_run"] and s["drones"] == 7
    assert s["kind"] == "flight" and s["backend"]["formation"] in ("numpy", "fused")
    names = {p.name for p in out.iterdir()}
    assert {"flight.json", "flight.npz", "setpoints.csv", "packets.csv", "flight.png",
            "flight.gif", "summary.json", "trajectories.npz", "estimates.png"} <= names
    assert main(["fly", "crazyflie-7", "--body", "cflib", "--dry-run", "--setpoint-hz",
                 "5"]) == 0
    text = capsys.readouterr().out
    # the summary, not the stream: a few lines, the packet count last
    assert len(text.splitlines()) < 20 and "full_state" not in text
    assert "packets recorded (--out DIR writes them to packets.csv" in text.splitlines()[-1]
    assert main(["fly", "crazyflie-7", "--body", "cflib", "--dry-run", "--setpoint-hz",
                 "5", "--packets"]) == 0
    text = capsys.readouterr().out
    assert "full_state  pos (1.333, -0.667, 0.100)" in text and text.count("stop") >= 7
    assert "flight on cflib (dry run: no radio)" in text


def test_the_former_backend_flag_still_flies_with_a_one_line_notice(capsys):
    assert main(["fly", "crazyflie-7", "--backend", "kinematic", "--json", "-q"]) == 0
    out, err = capsys.readouterr()
    assert err == "polyform: notice: fly --backend is now called --body\n"
    s = json.loads(out)
    assert s["body"] == "kinematic"
    assert main(["fly", "--backend", "kinematic", "--body", "kinematic"]) == 2
    assert "not both" in capsys.readouterr().err


@pytest.mark.parametrize("args,msg", [
    (["hexagon-120", "--arena", "-2,2,-2,2"], "refused: drone 0 would leave the arena"),
    (["crazyflie-7", "--arena", "1,2"], "--arena must be X0,X1,Y0,Y1"),
    (["crazyflie-7", "--arena", "2,1,0,1"], "arena must be finite x0 < x1"),
    (["crazyflie-7", "--body", "cflib", "--uris", "radio://0/80/2M"], "7 drones but 1 URI"),
    (["crazyflie-7", "--dry-run"], "--dry-run goes with --body cflib"),
    (["crazyflie-7", "--packets"], "--packets goes with --dry-run"),
    (["crazyflie-7", "--mocap-noise", "-1"], "--mocap-noise must be"),
    (["crazyflie-7", "--height", "0"], "height must be a finite number > 0"),
    (["crazyflie-7", "--body", "drone"], "unknown body 'drone'"),
])
def test_cli_fly_bad_input(args, msg, capsys):
    assert main(["fly", *args]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.crazyflie
@pytest.mark.parametrize("strategy", ["latest", "two-instant", "echo", "token"])
def test_crazyflow_flies_the_paper_experiment(strategy):
    pytest.importorskip("crazyflow")
    res = fly({**_builtin("crazyflie-7"), "estimation": {**_builtin("crazyflie-7")["estimation"],
                                                         "strategy": strategy}},
              backend="crazyflow")
    s = res.summary()
    assert [c["estimate"] for c in s["chains"]] == [2, 3, 2]
    assert s["final_vertex_error"] < 0.05
    assert s["min_separation_m"] > 0.25
    assert 0 < s["max_tracking_error_m"] < 0.2
    flown = res.log["flown"]
    assert np.all(np.isfinite(flown)) and flown[-1, :, 2].max() < 0.1  # landed


@pytest.mark.crazyflie
def test_crazyflow_with_motion_capture_noise():
    pytest.importorskip("crazyflow")
    res = fly("crazyflie-7", backend="crazyflow", mocap_noise=0.001, seed=1)
    assert [c["estimate"] for c in res.summary()["chains"]] == [2, 3, 2]


def _builtin(name):
    from polyformation.io.scenario import scenario_data

    return scenario_data(name)[0]


@pytest.mark.slow
def test_counting_that_never_ends_is_cut_after_twice_the_prediction():
    # 5 cm of motion-capture noise: one count is never declared final; the ground station
    # switches at max(2 K, K + 100) with the latest rounded estimate, marked as not stopped
    k_pred = predict("crazyflie-7").run.estimation.steps
    res = fly("crazyflie-7", mocap_noise=0.05, seed=0)
    s = res.summary()
    assert s["estimation_steps"] == max(2 * k_pred, k_pred + 100)
    assert any(c["stopped_step"] is None for c in s["chains"])
    assert not res.run.estimation.complete


def test_a_real_flight_without_a_radio_ends_in_one_line(monkeypatch, capsys):
    import cflib.drivers.crazyradio as radio

    monkeypatch.setattr(radio, "get_serials", lambda: ())
    assert main(["fly", "crazyflie-7", "--body", "cflib"]) == 1
    err = capsys.readouterr().err
    assert err == ("polyform: flight ended: no Crazyradio dongle found: radio:// URIs need one "
                   "plugged in (--dry-run flies without)\n")


def test_crazyflow_after_scipy_without_its_flag_is_one_line(monkeypatch):
    import sys
    import types

    from polyformation.runtime.crazyflow_body import require_crazyflow

    monkeypatch.setitem(sys.modules, "scipy", sys.modules.get("scipy", types.ModuleType("scipy")))
    monkeypatch.delenv("SCIPY_ARRAY_API", raising=False)
    with pytest.raises(InputError, match="set SCIPY_ARRAY_API=1"):
        require_crazyflow()


class _Drifting(Body):
    """A body whose drones drift away from their setpoints once the formation starts (at
    0.5 m/s, under the speed limit: the arena is what is broken)."""

    def _setpoint(self, t, pos, vel, phase):
        self.drift = getattr(self, "drift", 0.0) + (0.01 if phase == "formation" else 0.0)
        return pos + np.array([self.drift, 0.0, 0.0])


def test_a_drone_out_of_the_arena_in_flight_lands_every_drone():
    body = _Drifting(7, 50)
    with pytest.raises(BodyError, match=r"drone \d flew out of the arena .* in the formation"):
        fly("crazyflie-7", body=body)
    log = body.log.arrays()
    assert log["phase"][-1] == 5 and np.all(np.abs(log["ref"][-1, :, 2]) < 1e-12)


@pytest.mark.parametrize("change,msg", [
    ({"estimation": {"excitation": [0, 0]}}, "excitation must be a finite, non-zero"),
    ({"initial": {"positions": [[0, 0]] * 6}}, "initial.positions has 6 rows but there are 7"),
    ({"flight": {"arena": [0, 1, 1, 0]}}, "arena must be finite x0 < x1"),
])
def test_bad_flight_keys_are_one_line(change, msg):
    from polyformation.io.scenario import BUILTIN, load_scenario

    with pytest.raises(InputError, match=msg):
        load_scenario({**BUILTIN["crazyflie-7"], **change})
