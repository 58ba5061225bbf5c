"""The live view (``viz.live``, ``polyform run --live``): a WebSocket client speaking Foxglove's
protocol connects to a run while it runs, subscribes to every channel and receives each
frame the engine keeps, equal to the result's positions and times; two clients at once; a
client that connects after the last frame gets the latest state; bad endpoints refused."""

import numpy as np
import pytest

from polyformation.errors import InputError
from polyformation.io.scenario import load_scenario
from polyformation.sim.simulation import run_scenario
from polyformation.viz.live import LiveView, parse_endpoint
from polyformation.viz.record import POINT, read_points, recording_frames

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
pytest.importorskip("websockets", reason="the test extra's websockets")

from foxglove_client import Client, _positions, _wait_for  # noqa: E402


@pytest.mark.parametrize("name,perturb", [("triangle-7", None), (
    "triangle-7", {"max_speed": 0.5, "crashes": [{"robot": 3, "step": 100}],
                   "silence_timeout": 20})])
def test_two_clients_see_every_frame_live_and_a_late_one_the_latest(name, perturb):
    sc = load_scenario(name)
    view = LiveView(sc, port=0, speed=0, max_rate=None)  # every frame
    try:
        a, b = Client(view.port), Client(view.port)
        assert set(a.channels) == {"/robots", "/scene", "/ring", "/formation", "/estimates",
                                   "/log"}
        # the server has taken both clients' subscriptions: nothing sent from now on is lost
        assert _wait_for(lambda: view.subscriptions == 2 * 6), view.subscriptions
        res = run_scenario(sc, perturbations=perturb, progress=view.progress(None))
        view.finish(res)
        t = res.time
        counts = [e for e in recording_frames(res)["events"] if e["kind"] == "estimate"]
        assert view.frames == t.size and len(counts) >= 3
        for c in (a, b):
            assert _wait_for(lambda: len(c.got.get("/robots", [])) == t.size
                             and len(c.got.get("/estimates", [])) == len(counts))
            msgs = c.got["/robots"]
            assert [ns for ns, _ in msgs] == [int(round(x * 1e9)) for x in t]
            pos = res.positions if perturb is None else res.positions[:, 0]
            back = _positions(msgs)
            seen = np.isfinite(pos)
            np.testing.assert_allclose(back[seen], pos[seen], atol=1e-6)
            assert c.got["/formation"][-1][1]["max_vertex_error"] < 1e-2
            assert len(c.got["/scene"][-1][1].entities[0].lines) == 2
            # /ring where the ring changes (once; twice with the crash), and the target
            # placed at the frame's first vertex robot: /ring's, then /formation's if it moves
            assert len(c.got["/ring"]) == (1 if perturb is None else 2)
            sent = sorted([(ns, 0, m) for ns, m in c.got["/ring"]]
                          + [(ns, 1, m) for ns, m in c.got["/formation"] if "target" in m],
                          key=lambda x: x[:2])
            at, ring, target = 0, None, None
            for k, (ns, _) in enumerate(msgs):
                while at < len(sent) and sent[at][0] <= ns:
                    ring = sent[at][2] if sent[at][1] == 0 else ring
                    target = np.asarray(sent[at][2]["target"])
                    at += 1
                np.testing.assert_allclose(target[0], back[k][ring["vertices"][0]], atol=1e-6)
        if perturb is not None:  # the crash: the robot removed is grey, and the log says so
            rgba = np.frombuffer(a.got["/robots"][-1][1].data, dtype=POINT)
            assert ((rgba["red"] == rgba["green"]) & (rgba["green"] == rgba["blue"])).sum() == 1
            assert any("removed from the ring" in m.message for _, m in a.got["/log"])
        a.close(), b.close()
        late = Client(view.port)  # after the last frame: the latest of every channel
        assert _wait_for(lambda: "/robots" in late.got and "/scene" in late.got)
        np.testing.assert_allclose(_positions(late.got["/robots"][-1:])[0],
                                   _positions(a.got["/robots"][-1:])[0], atol=1e-12)
        late.close()
    finally:
        view.close()


def test_a_run_faster_than_real_time_sends_at_most_max_rate_frames_and_the_last():
    sc = load_scenario("hexagon-120")
    view = LiveView(sc, port=0, speed=0, max_rate=20.0)
    try:
        c = Client(view.port)
        assert _wait_for(lambda: view.subscriptions == 6)
        import time

        t0 = time.monotonic()
        res = run_scenario(sc, progress=view.progress(None))
        view.finish(res)
        wall = time.monotonic() - t0
        assert _wait_for(lambda: len(c.got.get("/estimates", [])) == 6)
        got = c.got["/robots"]
        assert 2 <= len(got) <= 20 * wall + 2 < res.time.size
        assert got[-1][0] == int(round(res.time[-1] * 1e9))  # the last frame is sent
        np.testing.assert_allclose(_positions(got[-1:])[0], res.positions[-1], atol=1e-6)
        assert c.got["/scene"][-1][0] == got[-1][0]
        c.close()
    finally:
        view.close()


def test_the_run_is_paced_to_its_own_time():
    import time

    sc = load_scenario("triangle-7").replace(formation={"max_steps": 60})
    view = LiveView(sc, port=0, speed=200.0)
    try:
        t0 = time.monotonic()
        res = run_scenario(sc, skip_estimation=True, progress=view.progress(None))
        wall = time.monotonic() - t0
    finally:
        view.close()
    assert wall >= res.time[-1] / 200.0 * 0.95


def test_bad_endpoints_are_refused_in_one_line(capsys):
    from polyformation.cli import main

    for text in ("host:port", "70000"):
        with pytest.raises(InputError):
            parse_endpoint(text)
    capsys.readouterr()
    assert main(["run", "triangle-7", "--live", "nope:x", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "HOST:PORT" in err and len(err.strip().splitlines()) == 1
    assert main(["run", "triangle-7", "--live", "0", "--live-speed", "-1", "--quiet"]) == 2
    assert ">= 0" in capsys.readouterr().err


def test_a_flight_is_served_live_on_its_clock_with_setpoints_and_flown_positions():
    from polyformation.runtime.flight import fly

    sc = load_scenario("crazyflie-7")
    view = LiveView(sc, port=0, speed=0, max_rate=None, flight=True)
    try:
        c = Client(view.port)
        assert {"/flight/setpoints", "/flight/flown"} <= set(c.channels)
        assert _wait_for(lambda: view.subscriptions == 8)
        res = fly(sc, progress=view.progress(None))
        view.finish(res)
        log, run = res.log, res.run
        assert _wait_for(lambda: len(c.got.get("/estimates", [])) == 3
                         and len(c.got.get("/robots", [])) == run.time.size)
        robots = c.got["/robots"]
        start = robots[0][0] / 1e9  # the program starts after the takeoff
        assert 0 < start < log["t"][-1]
        np.testing.assert_allclose([ns / 1e9 - start for ns, _ in robots], run.time, atol=1e-9)
        np.testing.assert_allclose(_positions(robots), run.positions, atol=1e-6)
        sp, flown = c.got["/flight/setpoints"], c.got["/flight/flown"]
        assert len(sp) == len(flown) == log["t"].size - 1  # every setpoint after the start
        np.testing.assert_allclose([ns / 1e9 for ns, _ in sp], log["t"][1:], atol=1e-9)
        xyz = np.array([[np.frombuffer(m.data, dtype=POINT)[k] for k in "xyz"]
                        for _, m in flown]).transpose(0, 2, 1)
        np.testing.assert_allclose(xyz, log["flown"][1:], atol=1e-9)
        phases = [m.message for _, m in c.got["/log"] if m.message.startswith("flight: ")]
        assert phases[:2] == ["flight: takeoff", "flight: hover"] and "flight: land" in phases
        # the counts, on the flight's clock too
        stops = sorted(ch["stopped_step"] for ch in res.summary()["chains"])
        got = sorted(ns / 1e9 - start for ns, _ in c.got["/estimates"])
        np.testing.assert_allclose(got, np.array(stops) * sc.estimation.dt, atol=1e-6)
        c.close()
    finally:
        view.close()


@pytest.mark.parametrize("transport", ["loopback", pytest.param("zenoh", marks=pytest.mark.slow)])
def test_a_swarm_is_served_live_from_what_its_robots_publish(transport):
    """The ground station serves what the robots publish: each frame's robots where the
    robots said they were, a few instants back at most; the killed robot grey and its fault
    logged, the joined one in the ring; the counts as the vertex robots report them; and the
    last frame the last instant the robots publish, equal to the result."""
    from polyformation.runtime.launcher import parse_fault, run_swarm
    from polyformation.runtime.watch import STALE

    sc = load_scenario("triangle-7")
    view = LiveView(sc, port=0, speed=0, max_rate=None)
    try:
        c = Client(view.port)
        assert _wait_for(lambda: view.subscriptions == 6)
        faults = [parse_fault("kill", "2@150"), parse_fault("join", "5@300")]
        res = run_swarm(sc, faults=faults, transport=transport, timeout=120,
                        progress=view.progress(None))
        view.finish()
        m = res.result
        # the last instant a robot publishes is the one before its last (the last it only
        # logs): the view's last frame
        last = int(round((m.time[-1] - m.dt) * 1e9))
        assert _wait_for(lambda: len(c.got.get("/estimates", [])) == 3
                         and c.got.get("/robots", [(0, 0)])[-1][0] == last)
        robots = c.got["/robots"]
        assert len(robots) >= 5
        times = [ns for ns, _ in robots]
        assert times == sorted(set(times))
        pos = m.positions[:, 0]  # every instant (a short mission keeps them all)
        assert np.array_equal(m.record_steps, np.arange(m.steps + 1))
        for ns, msg in robots:
            step = int(round(ns / 1e9 / m.dt))
            got = read_points(msg.data)
            for r in range(got.shape[0]):
                if np.isfinite(got[r]).all():  # where it said it was, lately
                    # (the killed robot: where it was last seen)
                    back = pos[max(0, step - STALE if r != 2 else 0):step + 1, r]
                    assert np.isclose(back, got[r], atol=1e-9).all(axis=1).any(), (step, r)
        end = read_points(robots[-1][1].data)
        np.testing.assert_allclose(np.delete(end, 2, 0), np.delete(pos[-2], 2, 0), atol=1e-9)
        rgba = np.frombuffer(robots[-1][1].data, dtype=POINT)
        grey = (rgba["red"] == rgba["green"]) & (rgba["green"] == rgba["blue"])
        assert grey.tolist() == [r == 2 for r in range(8)]  # the killed one, the joiner not
        assert any("robot 2 gone" in msg.message for _, msg in c.got["/log"])
        counts = sorted((e["chain"][0], e["estimate"]) for _, e in c.got["/estimates"])
        assert counts == [(0, 2), (2, 3), (5, 2)]
        assert c.got["/formation"][-1][1]["max_vertex_error"] < 1e-3
        c.close()
    finally:
        view.close()


def _serving(port: int, alive, timeout: float = 60.0) -> bool:
    """Whether something accepts connections on 127.0.0.1:``port`` before ``alive()`` is
    false or the time is up."""
    import socket
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end and alive():
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return True
        except OSError:
            time.sleep(0.02)
    return False


def _heard_where_they_were(t, got, res, window):
    """Each robot of a frame at ``t`` heard where the swarm's result has it within the
    ``window`` [s] before."""
    for r in range(got.shape[0]):
        if np.isfinite(got[r]).all():
            near = (res.time >= t - window - 1e-9) & (res.time <= t + 1e-9)
            back = res.positions[near, r]
            assert np.isclose(back, got[r], atol=1e-9).all(axis=1).any(), (t, r)


@pytest.mark.slow
def test_a_robot_process_serves_and_records_its_swarm_as_it_hears_it(tmp_path):
    """``polyform robot --live --record``: robot 3 of a swarm serves the swarm it hears on
    its session to a client that connects while it runs, and records every instant heard;
    both have the robots where the swarm's result has them."""
    import threading

    from test_record import _mcap

    from polyformation.runtime.launcher import run_swarm
    from polyformation.runtime.transport import free_ports
    from polyformation.runtime.watch import STALE
    from polyformation.sim.simulation import expected_steps

    sc = load_scenario("triangle-7")  # (its result keeps every instant)
    port, path, box = free_ports(1)[0], tmp_path / "robot3.mcap", {}
    args = {3: ["--live", f"127.0.0.1:{port}", "--record", str(path)]}
    th = threading.Thread(target=lambda: box.update(res=run_swarm(
        sc, robot_args=args, timeout=180)), daemon=True)
    th.start()
    assert _serving(port, th.is_alive), "robot 3 did not serve"
    c = Client(port)
    th.join(180)
    assert not th.is_alive() and "res" in box
    res = box["res"].result
    assert res.time.size == sum(expected_steps(sc))
    window = STALE * max(sc.estimation.dt, sc.formation.dt)
    assert _wait_for(lambda: len(c.got.get("/estimates", [])) == 3)
    live = c.got["/robots"]
    assert len(live) >= 3
    for ns, m in live:
        _heard_where_they_were(ns / 1e9, read_points(m.data), res, window)
    c.close()
    rec = _mcap(path)
    frames = rec["/robots"]
    assert len(frames) == res.time.size - 1  # every instant, but the last (never published)
    for lt, m in frames:
        _heard_where_they_were(lt / 1e9, read_points(m.data), res, window)
    np.testing.assert_allclose([lt / 1e9 for lt, _ in frames], res.time[:-1], atol=1e-9)
    assert sorted(e["estimate"] for _, e in rec["/estimates"]) == [2, 2, 3]


def test_polyform_view_live_writes_the_page_for_an_endpoint(tmp_path, capsys):
    from polyformation.cli import main

    page = tmp_path / "live.html"
    assert main(["view", "--live", "127.0.0.1:9123", "--out", str(page)]) == 0
    assert "plays ws://127.0.0.1:9123" in capsys.readouterr().out
    text = page.read_text()
    assert '"live":"ws://127.0.0.1:9123"' in text and "foxglove.sdk.v1" in text
    for args in (["view"], ["view", "triangle-7", "--live", "9000"],
                 ["view", "--live", "x:y"]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
