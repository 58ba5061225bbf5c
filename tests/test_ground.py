"""The ground station alone (``polyform ground``) and robots started by hand, each its own
``polyform robot`` process, all clients of one ``polyform router`` on loopback: the result
gathered over the bus, also when a robot is lost on the way. Every process is bounded in
time and ended by the test, also when it fails."""

import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

pytest.importorskip("zenoh")
pytest.importorskip("msgspec")

from polyformation.cli import main  # noqa: E402
from polyformation.runtime.launcher import parse_fault, run_swarm  # noqa: E402
from polyformation.runtime.transport import free_ports  # noqa: E402

from test_swarm import TIMEOUT, _recovered  # noqa: E402

PY = [sys.executable, "-m", "polyformation"]


def test_ground_refuses_bad_input_in_one_line(capsys):
    for args, says in ((["triangle-7", "--swarm", "x"], "give --connect ENDPOINT"),
                       (["triangle-7", "--swarm", "x", "--connect", "tcp/10.1.2.3:7447"],
                        "tcp/10.1.2.3:7447 is off loopback: give --key FILE"),
                       (["triangle-7", "--swarm", "a/b", "--connect", "tcp/127.0.0.1:1"],
                        "swarm name 'a/b'"),
                       (["triangle-7", "--swarm", "x", "--connect", "tcp/127.0.0.1:1",
                         "--rate", "0"], "--rate must be > 0")):
        assert main(["ground", *args, "-q"]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err, err


def start_by_hand(scenario, swarm, connect, ids, extra=None, prefix=None, key=None):
    """``polyform robot`` for each id, as a user would start them (stderr piped)."""
    procs = {}
    for i in ids:
        cmd = [*(prefix(i) if prefix else []), *PY, "robot", scenario, "--swarm", swarm,
               "--id", str(i), "--connect", connect(i), "--startup-timeout", "60",
               *(["--key", str(key)] if key else []), *(extra or {}).get(i, [])]
        procs[i] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True,
                                    start_new_session=True)
    return procs


def ground(scenario, swarm, connect, out=None, key=None, prefix=()):
    cmd = [*prefix, *PY, "ground", scenario, "--swarm", swarm, "--json", "-q",
           "--timeout", str(TIMEOUT), *sum((["--connect", c] for c in connect), []),
           *(["--out", str(out)] if out else []), *(["--key", str(key)] if key else [])]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def end_all(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.slow
def test_robots_started_by_hand_and_a_ground_station_alone():
    """A router, the ground station, then seven robots by hand; robot 3 freezes itself at
    instant 150 (SIGSTOP) and is never woken: its neighbours take it as gone after the
    silence limit, and the ground station gathers the rest: the run that ``polyform swarm
    --kill 3@150`` gives, to the last bit (robot 3's rows as the ground station heard them)."""
    from polyformation.runtime.ground import run_ground

    port = free_ports(1)[0]
    ep = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([*PY, "router", "--listen", ep], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              start_new_session=True)
    procs, got = [router], {}
    try:
        assert router.stderr.readline().startswith("router: listening on")
        station = threading.Thread(target=lambda: got.update(res=run_ground(
            "triangle-7", swarm="lab", connect=[ep], timeout=TIMEOUT)))
        station.start()
        robots = start_by_hand("triangle-7", "lab", lambda i: ep, range(7),
                               {i: ["--silence", "1"] + (["--freeze-at", "150"] if i == 3
                                                          else []) for i in range(7)})
        procs += robots.values()
        station.join(TIMEOUT)
        s = got["res"].summary()
        _recovered(s)
        (ev,) = s["events"]
        assert ev["what"] == "robot 3 gone" and ev["detected_by"] == [2, 4], ev
        assert s["robots"] == 6 and s["processes"] == 6
        assert s["transport"]["mode"] == "client of the router"
        for i, p in robots.items():
            if i != 3:
                assert p.wait(30) == 0, p.stderr.read()
        ref = run_swarm("triangle-7", faults=[parse_fault("kill", "3@150")], timeout=TIMEOUT)
        r = ref.summary()
        for key in ("final_vertex_error", "formation_converged_step", "chains", "vertices"):
            assert s[key] == r[key], key
        np.testing.assert_array_equal(got["res"].result.positions, ref.result.positions)
    finally:
        end_all(procs)
