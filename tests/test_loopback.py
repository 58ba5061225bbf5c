"""The robot program over the in-process transport (``runtime.loopback``): every robot a
thread of this process, the same ``RobotNode`` as a robot process, no network and no Zenoh.
Lockstep equals the simulation exactly, kills and joins take effect at their instants, and a
stranger's messages are dropped and counted, as over Zenoh (``test_swarm.py``, slow)."""

import math
import os
import threading
import time

import numpy as np
import pytest

pytest.importorskip("msgspec")

from polyformation.io.scenario import load_scenario  # noqa: E402
from polyformation.runtime import wire  # noqa: E402
from polyformation.runtime.launcher import equal_chains, parse_fault, run_swarm  # noqa: E402
from polyformation.runtime.loopback import LoopbackHub  # noqa: E402
from polyformation.runtime.transport import Keys  # noqa: E402
from polyformation.sim.simulation import run_scenario  # noqa: E402

TIMEOUT = 120


def _equal_to_the_simulation(res, sc):
    ref = run_scenario(sc)
    a, b = res.summary(), ref.summary()
    for key in ("chains", "estimation_steps", "formation_converged_step", "robots"):
        assert a[key] == b[key], key
    for phase in ("estimation", "formation"):
        np.testing.assert_array_equal(getattr(res.result, phase).positions,
                                      getattr(ref, phase).positions)
    np.testing.assert_array_equal(res.result.formation.velocities, ref.formation.velocities)
    return a


def test_a_ring_in_threads_equals_the_simulation_bit_for_bit():
    sc = equal_chains(12, 3, 300)
    s = _equal_to_the_simulation(run_swarm(sc, transport="loopback", timeout=TIMEOUT), sc)
    assert s["transport"]["middleware"] == "loopback" and s["processes"] == 0
    instants = s["estimation_steps"] + s["formation_steps"]
    assert s["messages_sent"] == 12 * instants and s["messages_dropped"] == {}
    assert s["messages_received"] >= 2 * 12 * instants


def _comparable(s):
    for key in ("wall_s", "run_wall_s", "rounds_per_s", "latency_mean_ms", "latency_max_ms",
                "cpu_per_instant_us", "pids", "messages_received", "messages_asked_again"):
        s.pop(key, None)
    for ev in s["events"]:
        ev.pop("detected_after_ms", None)
    return s


def test_kills_and_joins_take_effect_at_their_instants_and_the_ring_recovers():
    faults = [parse_fault("kill", "2@150"), parse_fault("join", "5@300")]
    runs = [run_swarm("triangle-7", faults=faults, transport="loopback",
                      timeout=TIMEOUT).summary() for _ in range(2)]
    assert _comparable(runs[0]) == _comparable(runs[1])
    s = runs[0]
    kill, join = s["events"]
    assert kill["leave"] == 2 and kill["detected_by"] == [1, 3]
    assert kill["what"] == "robot 2 killed (its thread stopped)"  # no process, no SIGKILL
    assert (s["threads"], s["processes"]) == (8, 0)  # 7 at the start, and the joiner
    assert kill["fault_instant"] == kill["instant"] == 150 == min(kill["detected_instants"])
    assert join["id"] == 7 and [t["instant"] for t in join["taken_by"]] == [300, 300]
    assert s["vertices"] == [0, 1, 5]  # robot 1, the killed vertex's predecessor, took over
    assert s["robots"] == 7 and [c["robots"] for c in s["chains"]] == [1, 3, 3]
    assert all(c["estimate"] == c["robots"] for c in s["chains"])
    assert s["final_vertex_error"] < 1e-3
    assert join["recovered_instant"] is not None  # (the join comes before the kill's recovery)


def _stranger(info, n, messages, done):
    """A participant of the same hub that publishes once every robot is up."""
    def run():
        t = info["hub"].transport()
        keys = Keys(info["swarm"])
        try:
            t_end = time.monotonic() + 30
            while len(t.alive(keys.alive("*"), 0)) < n + 1 and time.monotonic() < t_end:
                time.sleep(0.01)
            time.sleep(0.2)
            for key, payload, *_ in messages:
                t.put(key, payload)
        finally:
            t.close()
            done.set()
    threading.Thread(target=run, daemon=True).start()


def test_a_strangers_garbage_and_forgeries_move_nothing_and_are_all_counted(tmp_path):
    n, done, sent = 7, threading.Event(), []
    key = tmp_path / "swarm.key"
    key.write_bytes(os.urandom(32).hex().encode())

    def on_start(info):
        assert isinstance(info["hub"], LoopbackHub)
        swarm, keys = info["swarm"], Keys(info["swarm"])
        good = dict(swarm=swarm, step=3, q=(50.0, 50.0), v_succ=(9.0, 9.0), v_pred=(9.0, 9.0),
                    ver_succ=99, ver_pred=99)
        for j in range(n):
            for payload, why in [
                    (b"\x00garbage", "hmac"),  # under a key, nothing unsigned is read
                    (wire.encode(wire.Instant(**good, sender=j), None), "hmac"),
                    (wire.encode(wire.Instant(**{**good, "q": (math.nan, 1.0)}, sender=j),
                                 wire.read_key(key)), "nonfinite"),
                    (wire.encode(wire.Instant(**good, sender=(j + 3) % n), wire.read_key(key)),
                     "sender")]:
                sent.append((keys.robot(j), payload, why, 2))
        sent.append((keys.control, wire.encode(wire.Control(swarm=swarm, kind="switch",
                                                            step=3), None), "hmac", n))
        _stranger(info, n, sent, done)

    sc = load_scenario("triangle-7").replace({"formation.max_steps": 3000})
    res = run_swarm(sc, on_start=on_start, key_file=key, transport="loopback",
                    timeout=TIMEOUT)
    assert done.is_set()
    s = _equal_to_the_simulation(res, sc)  # nothing moved
    expected = {}
    for *_, why, receivers in sent:
        expected[why] = expected.get(why, 0) + receivers
    assert s["messages_dropped"] == expected and s["transport"]["hmac"]


def test_loopback_refuses_what_only_processes_do():
    from polyformation.errors import InputError

    with pytest.raises(InputError, match="--rate is not for --transport loopback"):
        run_swarm("triangle-7", transport="loopback", rate=50.0)
    with pytest.raises(InputError, match="unknown transport"):
        run_swarm("triangle-7", transport="carrier-pigeon")


@pytest.mark.parametrize("strategy", ["token", "echo"])
def test_the_event_strategies_in_threads_equal_the_simulation(strategy, tmp_path):
    """Counting by tokens and by an echo of motion (the compiled robot, where numba is
    installed) in the robot processes' own code, bit for bit as ``polyform run``."""
    from polyformation.robot.compiled import FastRobot, available, make_robot
    from polyformation.runtime.protocol import phase_params

    path = tmp_path / f"triangle-7-{strategy}.toml"
    path.write_text(f'name = "t"\nrobots = 7\nvertices = [0, 2, 5]\n'
                    f'r_star = [[1, -2], [2, 2], [-3, 0]]\n'
                    f'[estimation]\nstrategy = "{strategy}"\nalpha = 0.1\ndt = 1.0\n'
                    f'[formation]\nalpha = 0.3\ndt = 0.2\nmax_steps = 800\n')
    sc = load_scenario(str(path))
    compiled = isinstance(make_robot(phase_params(sc)[0], counting=True), FastRobot)
    assert compiled == available()
    s = _equal_to_the_simulation(run_swarm(sc, transport="loopback", timeout=TIMEOUT), sc)
    assert [c["estimate"] for c in s["chains"]] == [2, 3, 2]
    assert s["estimation_steps"] == (23 if strategy == "echo" else 3)  # 6 n + 5, n


def test_a_robot_thread_that_crashes_ends_the_swarm_with_its_error(monkeypatch):
    from polyformation.runtime.launcher import SwarmError
    from polyformation.runtime.node import RobotNode

    run = RobotNode.run

    def crash_robot_3(self):
        if self.id == 3:
            raise RuntimeError("its battery fell out")
        return run(self)

    monkeypatch.setattr(RobotNode, "run", crash_robot_3)
    t0 = time.monotonic()
    with pytest.raises(SwarmError, match="robot 3 failed: RuntimeError: its battery fell out"):
        run_swarm("triangle-7", transport="loopback", timeout=TIMEOUT)
    assert time.monotonic() - t0 < 15  # its neighbours do not wait out their start-up
    assert not [t for t in threading.enumerate() if t.name.startswith("robot-")]
