"""Every robot its own process over Zenoh (loopback only): lockstep equals the simulation,
kills and joins recover, hostile messages are dropped and counted, and no process outlives
the swarm. Every run here is bounded in time and cleans up every process it started."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("zenoh")
pytest.importorskip("msgspec")

from polyformation.cli import main  # noqa: E402
from polyformation.io.scenario import load_scenario, scenario_from_dict  # noqa: E402
from polyformation.runtime import wire  # noqa: E402
from polyformation.runtime.transport import Keys, open_session  # noqa: E402
from polyformation.sim.simulation import run_scenario  # noqa: E402
from polyformation.runtime.launcher import equal_chains, parse_fault, run_swarm  # noqa: E402

TIMEOUT = 240  # seconds for any one swarm


def ring_scenario(n, m=4, steps=600):
    """n robots, m equal chains (the 20-robot ring of 4 chains)."""
    return equal_chains(n, m, steps)


def assert_equals_simulation(res, sc):
    ref = run_scenario(sc)
    a, b = res.summary(), ref.summary()
    for key in ("chains", "estimation_steps", "formation_converged_step", "robots",
                "estimation_complete", "formation_steps"):
        assert a[key] == b[key], key
    assert a["final_vertex_error"] == pytest.approx(b["final_vertex_error"], abs=1e-12)
    np.testing.assert_allclose(res.result.estimation.positions, ref.estimation.positions,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.result.formation.positions, ref.formation.positions,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.result.formation.velocities, ref.formation.velocities,
                               rtol=0, atol=1e-12)
    # the real-valued estimates to rounding (a logarithm may differ in its last bit between
    # NumPy over one robot and the engine over a ring)
    np.testing.assert_allclose(res.result.estimation.value, ref.estimation.value, rtol=1e-14,
                               atol=0)
    return a


def test_triangle_7_in_lockstep_equals_polyform_run():
    res = run_swarm("triangle-7", timeout=TIMEOUT)
    s = assert_equals_simulation(res, load_scenario("triangle-7"))
    assert s["processes"] == 7 and len(s["pids"]) == 7
    assert s["transport"]["time"] == "lockstep" and s["transport"]["endpoints"] == \
        "tcp/127.0.0.1"
    assert s["messages_dropped"] == {} and s["events"] == []
    # every robot sent one message an instant, and heard both neighbours' (the lingering
    # end may bring a few repeats, never fewer)
    instants = s["estimation_steps"] + s["formation_steps"]
    assert s["messages_sent"] == 7 * instants
    assert s["messages_received"] >= 2 * 7 * instants
    assert s["rounds_per_s"] > 0


def test_swarm_refuses_bad_input_in_one_line(capsys, tmp_path):
    def refused(*args, fragment):
        rc = main([str(a) for a in args])
        out, err = capsys.readouterr()
        assert rc == 2 and out == "" and "Traceback" not in err, err
        assert len(err.strip().splitlines()) == 1 and fragment in err, err

    refused("swarm", "triangle-7", "--kill", "x", fragment="ROBOT@STEP")
    refused("swarm", "triangle-7", "--kill", "3@-2", fragment="ROBOT@STEP")
    refused("swarm", "triangle-7", "--kill", "99@5", fragment="robot 99 is not in the ring")
    refused("swarm", "triangle-7", "--kill", "0@5", "--kill", "1@5", "--kill", "2@5",
            "--kill", "3@5", "--kill", "4@6", fragment="at least 3 robots")
    refused("swarm", "triangle-7", "--freeze", "3@150+x", fragment="ROBOT@STEP[+SECONDS]")
    refused("swarm", "triangle-7", "--freeze", "3@150+0", fragment="0 < SECONDS < 3600")
    refused("swarm", "triangle-7", "--silence", "0.1", fragment="--silence must be at least")
    refused("robot", "triangle-7", "--swarm", "s", "--id", "0", "--silence", "0",
            fragment="--silence must be at least 0.5 s")
    refused("swarm", "triangle-7", "--rate", "0", fragment="--rate")
    refused("swarm", "triangle-7", "--rate", "10", "--lockstep", fragment="not both")
    short = tmp_path / "k"
    short.write_text("abc")
    refused("swarm", "triangle-7", "--key", short, fragment="at least 16 bytes")
    refused("swarm", "no-such-scenario", fragment="no-such-scenario")
    refused("swarm", "triangle-7", "--zenoh-config", tmp_path / "none.json5",
            fragment="--zenoh-config")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 3")
    refused("swarm", "triangle-7", "--zenoh-config", bad, fragment="expected")
    toml = tmp_path / "noisy.toml"
    toml.write_text('robots = 7\nvertices = [0, 2, 5]\nr_star = [[1, -2], [2, 2], [-3, 0]]\n'
                    '[perturbations]\nnoise_position = 0.01\n')
    refused("swarm", toml, fragment="without [perturbations]")
    refused("robot", "triangle-7", "--swarm", "a/b", "--id", "0", fragment="swarm name")
    refused("robot", "triangle-7", "--swarm", "s", "--id", "9", fragment="--id must be in")


@pytest.mark.slow
def test_a_20_robot_ring_of_4_chains_equals_the_simulation():
    sc = ring_scenario(20, 4, steps=400)
    assert_equals_simulation(run_swarm(sc, timeout=TIMEOUT), sc)


def _recovered(s, tolerance=1e-3):
    assert s["final_vertex_error"] < tolerance
    assert s["formation_converged_step"] is not None
    for c in s["chains"]:
        assert c["estimate"] == c["robots"], s["chains"]
    for ev in s["events"]:
        assert ev["recovered_instant"] is not None, ev


@pytest.mark.slow
def test_a_killed_or_frozen_robot_is_detected_by_both_neighbours_and_the_formation_recovers():
    """A kill, and a freeze (SIGSTOP) detected by its silence: the same run to the last bit
    in lockstep; the freeze seen within the silence limit + 50 ms, the swarm going on; the
    frozen robot, woken after 3 s, leaves with one line (exit status 3)."""
    res = run_swarm("triangle-7", faults=[parse_fault("kill", "3@150")], timeout=TIMEOUT)
    s = res.summary()
    _recovered(s)
    (ev,) = s["events"]
    assert ev["leave"] == 3 and ev["detected_by"] == [2, 4]
    assert ev["instant"] >= 150 and ev["detected_after_ms"] is not None
    assert s["robots"] == 6
    assert [c["robots"] for c in s["chains"]] == [2, 2, 2]
    frozen = run_swarm("triangle-7", faults=[parse_fault("freeze", "3@150+3")], silence=1.0,
                       timeout=TIMEOUT)
    f = frozen.summary()
    (fe,) = f["events"]
    assert fe["what"] == "robot 3 frozen (SIGSTOP)" and fe["detected_by"] == [2, 4]
    # (the robot's word that it stops leaves 50 ms before it does)
    assert max(fe["detected_after_ms"]) - 50 <= 1000 + 50, fe
    np.testing.assert_array_equal(frozen.result.positions, res.result.positions)
    assert f["final_vertex_error"] == s["final_vertex_error"]
    end = frozen.logs[3]["end"]
    assert end["status"] == 3 and end["why"].startswith("robot 3: silent for 3.") and \
        end["why"].endswith("its neighbours close the ring without it; stopping")
    assert [e["what"] for e in frozen.logs[3]["events"]][-2:] == ["frozen", "dropped"]


@pytest.mark.slow
def test_a_killed_vertex_robot_hands_its_role_over():
    res = run_swarm("triangle-7", faults=[parse_fault("kill", "2@150")], timeout=TIMEOUT)
    s = res.summary()
    _recovered(s)
    assert s["vertices"] == [0, 1, 5]  # robot 1, its predecessor, took the role
    assert [c["robots"] for c in s["chains"]] == [1, 3, 2]
    assert s["events"][0]["detected_by"] == [1, 3]


@pytest.mark.slow
def test_a_new_robot_joins_and_its_chain_is_counted_again():
    res = run_swarm("triangle-7", faults=[parse_fault("join", "3@100")], timeout=TIMEOUT)
    s = res.summary()
    _recovered(s)
    assert s["robots"] == 8
    assert [c["robots"] for c in s["chains"]] == [2, 4, 2]
    (ev,) = s["events"]
    assert ev["id"] == 7 and sorted(t["by"] for t in ev["taken_by"]) == [3, 4]


# --- hostile messages
def _hostile(swarm, n):
    """What a stranger publishes: (key, payload, the reason each receiver drops it, receivers)."""
    keys = Keys(swarm)
    out = []
    for j in range(n):
        nb = [(j - 1) % n, (j + 1) % n]
        good = dict(swarm=swarm, sender=j, step=3, q=(50.0, 50.0), v_succ=(9.0, 9.0),
                    v_pred=(9.0, 9.0), ver_succ=99, ver_pred=99)
        for payload, why in [
                (b"\x00garbage", "decode"), (b"", "decode"),
                (wire.encode(wire.Report(swarm=swarm, sender=j, step=3, kind="final"), None),
                 "decode"),
                (wire.encode(wire.Instant(**{**good, "schema": 7}), None), "schema"),
                (wire.encode(wire.Instant(**{**good, "swarm": "elsewhere"}), None), "swarm"),
                (wire.encode(wire.Instant(**{**good, "sender": (j + 3) % n}), None), "sender"),
                (wire.encode(wire.Instant(**{**good, "step": 10**7}), None), "step"),
                (wire.encode(wire.Instant(**{**good, "q": (math.nan, 1.0)}), None),
                 "nonfinite")]:
            out.append((keys.robot(j), payload, why, len(nb)))
    for payload in (b"junk", wire.encode(wire.Control(swarm=swarm, kind="stop", step=1,
                                                      schema=3), None)):
        out.append((keys.control, payload, "decode" if payload == b"junk" else "schema", n))
    return out


def _long_triangle(steps=6000):
    """triangle-7 with a formation long enough for a stranger to join in while it runs."""
    data = load_scenario("triangle-7").model_dump(mode="json", exclude_none=True)
    data["formation"]["max_steps"] = steps
    return scenario_from_dict(data, source="triangle-7, long")


def _publisher(info, n, messages, done):
    """A stranger's session: it waits until every robot is up, then publishes."""
    def run():
        s = open_session(None, info["endpoints"])
        try:
            keys = Keys(info["swarm"])
            t_end = time.monotonic() + 60
            while time.monotonic() < t_end:
                up = list(s.liveliness().get(keys.alive("*"), timeout=1.0))
                if len([r for r in up if r.ok is not None]) >= n + 1:
                    break
                time.sleep(0.05)
            time.sleep(0.3)
            for key, payload, *_ in messages:
                s.put(key, payload)
            done.t = time.monotonic()
            time.sleep(0.5)
        finally:
            s.close()
            done.set()
    threading.Thread(target=run, daemon=True).start()


@pytest.mark.slow
def test_garbage_and_forged_messages_move_nothing_and_are_all_counted():
    n = 7
    done = threading.Event()
    holder = {}

    def on_start(info):
        holder["msgs"] = _hostile(info["swarm"], n)
        _publisher(info, n, holder["msgs"], done)

    sc = _long_triangle()
    res = run_swarm(sc, on_start=on_start, timeout=TIMEOUT)
    t_end = time.monotonic()
    assert done.is_set() and done.t < t_end - 1.0, "the stranger published too late"
    assert_equals_simulation(res, sc)  # nothing moved
    expected = {}
    for _, _, why, receivers in holder["msgs"]:
        expected[why] = expected.get(why, 0) + receivers
    assert res.summary()["messages_dropped"] == expected


@pytest.mark.slow
def test_with_a_key_a_publisher_without_it_changes_no_robot(tmp_path):
    key = tmp_path / "swarm.key"
    key.write_bytes(os.urandom(32).hex().encode())
    n, done, holder = 7, threading.Event(), {}

    def on_start(info):
        keys = Keys(info["swarm"])
        # perfect forgeries of every robot's messages of the first instants, without the key
        holder["msgs"] = [(keys.robot(j), wire.encode(wire.Instant(
            swarm=info["swarm"], sender=j, step=k, q=(40.0, -40.0), v_succ=(5.0, 5.0),
            v_pred=(5.0, 5.0), ver_succ=1, ver_pred=1, pred=(j - 1) % n, succ=(j + 1) % n),
            None), "hmac", 2) for j in range(n) for k in range(20)]
        holder["msgs"].append((keys.control, wire.encode(wire.Control(
            swarm=info["swarm"], kind="switch", step=3), None), "hmac", n))
        _publisher(info, n, holder["msgs"], done)

    sc = _long_triangle()
    res = run_swarm(sc, key_file=key, on_start=on_start, timeout=TIMEOUT)
    t_end = time.monotonic()
    assert done.is_set() and done.t < t_end - 1.0, "the stranger published too late"
    s = assert_equals_simulation(res, sc)
    assert s["transport"]["hmac"] is True
    assert s["messages_dropped"] == {"hmac": len(holder["msgs"]) * 2 - 2 + n}


# --- no orphans
def _children(pid):
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _alive(pids):
    alive = []
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as fh:
                if fh.read().rsplit(")", 1)[1].split()[0] != "Z":
                    alive.append(p)
        except OSError:
            continue
    return alive


def _launch_long_swarm(*extra):
    proc = subprocess.Popen([sys.executable, "-m", "polyformation", "swarm", "triangle-7",
                             "--max-steps", "1000000", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 90
    kids = []
    while time.monotonic() < t_end and len(kids) < 7:
        time.sleep(0.2)
        kids = _children(proc.pid)
    assert len(kids) == 7, "the robots did not start"
    time.sleep(3.0)  # they are running now
    return proc, kids


def _gone(kids, within=15.0):
    t_end = time.monotonic() + within
    while time.monotonic() < t_end and _alive(kids):
        time.sleep(0.1)
    left = _alive(kids)
    for p in left:  # never leave anything behind, even when the test fails
        os.kill(p, signal.SIGKILL)
    return left


@pytest.mark.slow
def test_ctrl_c_ends_every_robot_and_exits_130():
    proc, kids = _launch_long_swarm()
    try:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(30)
    finally:
        proc.kill()
    assert rc == 130
    assert _gone(kids) == []


@pytest.mark.slow
def test_a_killed_launcher_leaves_no_robot_behind():
    proc, kids = _launch_long_swarm()
    proc.kill()
    proc.wait(10)
    assert _gone(kids) == []


@pytest.mark.slow
def test_a_terminated_launcher_of_a_clock_driven_swarm_leaves_no_robot_behind():
    proc, kids = _launch_long_swarm("--rate", "200")
    proc.terminate()  # SIGTERM: Python's default, no clean-up of its own
    proc.wait(10)
    assert _gone(kids) == []


@pytest.mark.slow
def test_a_stopped_neighbour_is_waited_for_with_a_bound_and_said_so():
    """With a silence limit (5 s) longer than the wait (2 s), a stopped robot is not yet
    taken as gone when its neighbours' wait runs out: they give up, saying for whom."""
    holder = {}

    def on_start(info):
        def stop_later():
            time.sleep(10.0)
            os.kill(info["pids"][3], signal.SIGSTOP)
            holder["stopped"] = True
        threading.Thread(target=stop_later, daemon=True).start()
        holder["pids"] = list(info["pids"].values())

    from polyformation.runtime.launcher import SwarmError

    t0 = time.monotonic()
    # the robots beside it wait first; whoever's bound runs out first says whom it waited for
    with pytest.raises(SwarmError, match=r"waited \d+\.\d s for robot \d+'s instant \d+"):
        run_swarm("triangle-7", formation_steps=10**6, wait_timeout=2.0, on_start=on_start,
                  timeout=TIMEOUT, silence=5.0)
    assert holder.get("stopped") and time.monotonic() - t0 < 60
    assert _gone(holder["pids"], within=5.0) == []


@pytest.mark.slow
def test_on_a_real_time_clock_the_counts_hold(tmp_path):
    res = run_swarm("triangle-7", rate=100.0, formation_steps=200, timeout=TIMEOUT)
    s = res.summary()
    assert s["transport"]["time"] == "rate 100 Hz"
    assert [c["estimate"] for c in s["chains"]] == [2, 3, 2]
    assert s["stale_inputs"] >= 0
    written = res.save(tmp_path / "out", figures=False)
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["processes"] == 7
    assert written


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["echo", "token"])
def test_the_event_strategies_in_robot_processes_equal_polyform_run(strategy, tmp_path):
    """One process per robot over Zenoh counts by an echo of motion (``fast``) or passes the
    hop-count token in its messages (``token``), and gives ``polyform run``'s numbers."""
    path = tmp_path / f"triangle-7-{strategy}.toml"
    path.write_text(f'name = "t"\nrobots = 7\nvertices = [0, 2, 5]\n'
                    f'r_star = [[1, -2], [2, 2], [-3, 0]]\n'
                    f'[estimation]\nstrategy = "{strategy}"\nalpha = 0.1\ndt = 1.0\n'
                    f'[formation]\nalpha = 0.3\ndt = 0.2\nmax_steps = 1500\n')
    res = run_swarm(str(path), timeout=TIMEOUT)
    s = assert_equals_simulation(res, load_scenario(str(path)))
    assert [c["estimate"] for c in s["chains"]] == [2, 3, 2]
    assert s["estimation_steps"] == (23 if strategy == "echo" else 3)  # 6 n + 5, n


@pytest.mark.slow
def test_a_swarm_with_kills_and_joins_writes_a_folder_that_view_and_animate_open(tmp_path,
                                                                                capsys):
    out = tmp_path / "swarm"
    args = ["swarm", "triangle-7", "--kill", "3@150", "--join", "5@300", "--out", str(out)]
    try:
        import foxglove  # noqa: F401  (the live extra: the recording too)
        args += ["--record", str(tmp_path / "swarm.mcap")]
    except ImportError:
        pass
    assert main(args) == 0
    with np.load(out / "mission.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    assert main(["animate", str(out), "--out", str(tmp_path / "x.gif"), "--duration", "1",
                 "--size", "200", "--quiet"]) == 0
    assert main(["view", str(out), "--out", str(tmp_path / "x.html")]) == 0
    from polyformation.sim.simulation import load_run

    res = load_run(out)
    orders = [t["order"] for t in res.topologies]
    assert 3 in orders[0] and 3 not in orders[-1] and 7 in orders[-1]
    if "--record" in args:  # the recording's robots are the swarm's, the joined one too
        from test_record import _mcap

        from polyformation.viz.record import read_points, recording_frames

        got = _mcap(tmp_path / "swarm.mcap")["/robots"]
        back = np.array([read_points(m.data) for _, m in got])
        np.testing.assert_allclose(back, recording_frames(res)["positions"], atol=1e-6,
                                   equal_nan=True)
        assert np.isnan(back[0, 7]).all() and np.isfinite(back[-1, 7]).all()


def _comparable(summary: dict) -> dict:
    """A swarm's summary without what timing and processes change from run to run."""
    s = json.loads(json.dumps(summary))
    for key in ("pids", "wall_s", "rounds_per_s", "latency_mean_ms", "latency_max_ms",
                "run_wall_s", "cpu_per_instant_us", "messages_sent", "messages_received",
                "stale_inputs", "messages_asked_again"):
        s.pop(key, None)
    for ev in s["events"]:
        ev.pop("detected_after_ms", None)
    return s


@pytest.mark.slow
def test_lockstep_kills_and_joins_take_effect_at_exactly_their_instant():
    faults = [parse_fault("kill", "3@150"), parse_fault("join", "5@300")]
    runs = [run_swarm("triangle-7", faults=faults, timeout=TIMEOUT).summary() for _ in range(3)]
    assert _comparable(runs[0]) == _comparable(runs[1]) == _comparable(runs[2])
    kill, join = runs[0]["events"]
    # instants count from the start, as polyform run's
    assert runs[0]["formation_start"] == runs[0]["switch_instant"] == 65
    assert kill["fault_instant"] == kill["instant"] == 150
    assert kill["detected_instants"] == [150, 150]
    assert join["instant"] == 300 and [t["instant"] for t in join["taken_by"]] == [300, 300]


@pytest.mark.slow
def test_a_kill_reports_the_same_instant_as_a_crash_in_polyform_run(capsys):
    assert main(["run", "triangle-7", "--crash", "3@150", "--json", "--quiet"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert main(["swarm", "triangle-7", "--kill", "3@150", "--json"]) == 0
    swarm = json.loads(capsys.readouterr().out)
    assert run["formation_start"] == swarm["formation_start"] == 65
    (crash,), (kill,) = run["events"], swarm["events"]
    assert crash["fault_instant"] == kill["fault_instant"] == 150
    # the simulated crash is noticed by its silence, the killed process by its token
    assert crash["instant"] == crash["after_formation_start"] + 65 > 150
    assert all("step" not in e for e in run["events"] + swarm["events"])


@pytest.mark.slow
def test_a_kill_or_join_before_the_phase_switch_is_refused_in_one_line(capsys):
    for flag in ("--kill", "--join"):
        rc = main(["swarm", "triangle-7", flag, "3@40", "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert "only after the phase switch" in err and "instants count from the start" in err


def test_a_swarm_this_machine_cannot_hold_is_refused_before_anything_starts(capsys, tmp_path,
                                                                            monkeypatch):
    import polyformation.runtime.launcher as swarm_mod

    big = tmp_path / "big.toml"
    big.write_text('name = "big"\nrobots = 100000\nshape = "regular:3"\nvertices = "auto"\n')
    started = []
    monkeypatch.setattr(swarm_mod, "_Launcher", lambda *a, **k: started.append(1))
    rc = main(["swarm", str(big)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "100000 robot processes need about" in err and "polyform run" in err
    # 300 processes under a 4 GB memory limit: the limit is named, and how many fit
    big.write_text(big.read_text().replace("100000", "300"))
    import polyformation.runtime.capacity as capacity

    monkeypatch.setattr(capacity, "available_memory",
                        lambda: (4 * 2**30, "the memory limit of this process's cgroup"))
    rc = main(["swarm", str(big)])
    err = capsys.readouterr().err
    assert rc == 2 and "300 robot processes need about 27.8 GB (95 MB each" in err
    assert "cgroup leaves 4.0 GB: this machine holds at most 43" in err
    assert started == []


def test_the_memory_left_is_read_from_the_kernel_or_a_cgroup():
    from polyformation.runtime.capacity import available_memory

    left, what = available_memory()
    assert 0 < left < 2**62 and ("memory" in what)


@pytest.mark.slow
def test_a_lonely_robot_honours_its_wait_timeout_at_start_up_and_says_whom_it_waits_for():
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "polyformation", "robot", "triangle-7", "--swarm",
                        f"lonely{os.getpid()}", "--id", "0", "--wait-timeout", "2"],
                       capture_output=True, text=True, timeout=60)
    took = time.monotonic() - t0
    assert p.returncode == 3 and took < 30, (p.returncode, took, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert lines[0].startswith("robot 0: waiting for robot 1 and robot 6 of swarm 'lonely")
    assert "did not appear within 2 s; giving up" in lines[-1]


def _router(port):
    """``polyform router`` on a loopback port, as its own process (its stderr piped)."""
    p = subprocess.Popen([sys.executable, "-m", "polyformation", "router", "--listen",
                          f"tcp/127.0.0.1:{port}"], stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    first = p.stderr.readline()
    assert first == f"router: listening on tcp/127.0.0.1:{port} (Ctrl-C to stop)\n", first
    return p


def test_polyform_router_carries_messages_and_tokens_between_clients_and_stops_cleanly():
    from polyformation.runtime.transport import ZenohTransport, free_ports

    port = free_ports(1)[0]
    p = _router(port)
    try:
        a = ZenohTransport(None, [f"tcp/127.0.0.1:{port}"])  # (listening nowhere: clients)
        b = ZenohTransport(None, [f"tcp/127.0.0.1:{port}"])
        ch = b.channel("demo/x")
        tok = a.token("demo/alive/a")
        time.sleep(0.3)
        a.put("demo/x", b"through the router")
        t_end, got = time.monotonic() + 5, None
        while got is None and time.monotonic() < t_end:
            got = ch.try_recv() or time.sleep(0.05)
        assert got == b"through the router"
        assert b.alive("demo/alive/**", timeout=2.0)
        tok.undeclare()
        a.close(), b.close()
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0
        assert p.stderr.read() == "router: stopped\n"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    busy = _router(free_ports(1)[0])  # a port in use: one line, exit 2
    try:
        port = busy.args[-1].rsplit(":", 1)[1]
        q = subprocess.run([sys.executable, "-m", "polyformation", "router", "--listen",
                            f"tcp/127.0.0.1:{port}"], capture_output=True, text=True,
                           timeout=30)
        assert q.returncode == 2 and len(q.stderr.strip().splitlines()) == 1, q.stderr
        assert q.stderr.startswith("polyform: error: cannot start a Zenoh router on tcp/")
    finally:
        busy.kill()
        busy.wait()


@pytest.mark.slow
def test_a_swarm_through_a_router_equals_polyform_run_and_repairs_a_kill():
    """Every robot and the ground station a client of one router: of the launcher's own
    (lockstep equal to the simulation), and of ``polyform router`` in its own process, where
    a killed robot is repaired around through it."""
    res = run_swarm("triangle-7", router="", timeout=TIMEOUT)
    s = assert_equals_simulation(res, load_scenario("triangle-7"))
    assert s["transport"]["mode"] == "client of the router"
    from polyformation.runtime.transport import free_ports

    port = free_ports(1)[0]
    p = _router(port)
    try:
        sc = ring_scenario(20)
        ep = f"tcp/127.0.0.1:{port}"
        res = run_swarm(sc, router=ep, faults=[parse_fault("kill", "7@300")], timeout=TIMEOUT)
        s = res.summary()
        assert s["transport"]["endpoints"] == ep
        _recovered(s)
        (ev,) = s["events"]
        assert ev["leave"] == 7 and ev["detected_by"] == [6, 8] and s["robots"] == 19
    finally:
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0


def test_an_endpoint_off_loopback_needs_a_key_or_a_zenoh_configuration(capsys, tmp_path):
    """Off loopback, a robot or a swarm's router is refused unless every message is signed
    (--key) or the Zenoh configuration file secures the link; one line naming the endpoint."""
    for args in (["robot", "triangle-7", "--swarm", "x", "--id", "0", "--connect",
                  "tcp/10.1.2.3:7447"],
                 ["robot", "triangle-7", "--swarm", "x", "--id", "0", "--endpoint",
                  "tcp/[fd00::2]:7447"],
                 ["swarm", "triangle-7", "--router", "tcp/192.168.7.1:7447", "-q"]):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and " is off loopback: give --key FILE" in err, err
    from polyformation.errors import InputError
    from polyformation.runtime.transport import require_secured

    key = tmp_path / "k"
    key.write_bytes(b"0123456789abcdef")
    require_secured(["tcp/10.1.2.3:7447"], key, None)  # signed: allowed
    require_secured(["tcp/10.1.2.3:7447"], None, tmp_path / "tls.json5")
    require_secured(["tcp/127.0.0.5:1", "tcp/[::1]:2", "tcp/localhost:3", None], None, None)
    with pytest.raises(InputError, match="tcp/8.8.8.8:7447 is off loopback"):
        require_secured(["tcp/127.0.0.1:1", "tcp/8.8.8.8:7447"], None, None)


@pytest.mark.slow
def test_a_router_killed_and_restarted_mid_run_the_robots_reconnect_and_go_on():
    """Every robot a client of a ``polyform router`` process that is killed at the anchor's
    instant 300 and started again on the same port half a second later: every token went
    with it and came back, nobody is taken as gone, and the lockstep run is still
    ``polyform run``'s."""
    from polyformation.runtime.transport import free_ports

    port = free_ports(1)[0]
    state = {"router": _router(port), "seen": 0, "down_s": None, "at": None}

    def restart():
        t0 = time.monotonic()
        state["router"].kill()
        state["router"].wait()
        time.sleep(0.5)
        state["router"] = _router(port)
        state["down_s"] = time.monotonic() - t0

    def progress(k):
        state["seen"] += k
        if state["seen"] >= 300 and state["at"] is None:
            state["at"] = state["seen"]
            threading.Thread(target=restart).start()

    sc = ring_scenario(12, 3, 600)
    try:
        res = run_swarm(sc, router=f"tcp/127.0.0.1:{port}", progress=progress,
                        timeout=TIMEOUT)
    finally:
        for _ in range(50):  # (the restart may still be under way)
            if state["down_s"] is not None:
                break
            time.sleep(0.1)
        state["router"].kill()
        state["router"].wait()
    assert state["down_s"] >= 0.5 and state["at"] < 665, state
    s = assert_equals_simulation(res, sc)
    assert s["events"] == [] and s["robots"] == 12
