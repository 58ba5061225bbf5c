"""A swarm across simulated hosts: network namespaces on a bridge, made and removed by the
test itself (root and iproute2; without them the tests that make hosts are skipped with the
reason), a Zenoh router on each host, its robots its clients, the routers linked. Every
message between hosts crosses the bridge, to the namespaces' own addresses only. No
namespace, bridge or process is left behind, also when a run fails."""

import json
import os
import shutil
import socket
import subprocess
import sys
import threading

import numpy as np
import pytest

pytest.importorskip("zenoh")
pytest.importorskip("msgspec")

from polyformation.cli import main  # noqa: E402
from polyformation.io.scenario import load_scenario  # noqa: E402
from polyformation.runtime.hosts import SimulatedHosts, hosts_available  # noqa: E402
from polyformation.runtime.launcher import SwarmError, parse_fault, run_swarm  # noqa: E402

from test_swarm import TIMEOUT, _recovered, assert_equals_simulation, ring_scenario  # noqa: E402

PY = [sys.executable, "-m", "polyformation"]

WHY = hosts_available()
needs_hosts = pytest.mark.skipif(WHY is not None, reason=str(WHY))


def _ours() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return [ln.split()[0] for ln in out.splitlines()
            if ln.startswith(f"polyform-{os.getpid()}-")]


def _bridges() -> list[str]:
    out = subprocess.run(["ip", "-o", "link", "show", "type", "bridge"], capture_output=True,
                         text=True).stdout
    return [ln.split(":")[1].strip() for ln in out.splitlines()
            if ln.split(":")[1].strip().startswith("pf")]


@pytest.fixture
def hosts_cleaned():
    """Whatever a test leaves of its hosts is removed after it, and the test fails for it."""
    before = set(_bridges())
    yield
    left, bridges = _ours(), sorted(set(_bridges()) - before)
    for ns in left:
        subprocess.run(["ip", "netns", "delete", ns], capture_output=True)
    for br in bridges:
        subprocess.run(["ip", "link", "delete", br], capture_output=True)
    assert not left and not bridges, (left, bridges)


@needs_hosts
def test_simulated_hosts_reach_each_other_and_are_removed(hosts_cleaned):
    with SimulatedHosts(2) as H:
        assert len(_ours()) == 2 and H.bridge in _bridges()
        # a listener on host 1 is reached from host 0, at host 1's own address
        listen = subprocess.Popen(
            [*H.prefix(1), sys.executable, "-c",
             "import socket; s = socket.socket(); s.bind(('%s', 7999)); s.listen(); "
             "print('up', flush=True); c, _ = s.accept(); c.sendall(b'hi')" % H.address(1)],
            stdout=subprocess.PIPE, text=True)
        try:
            assert listen.stdout.readline() == "up\n"
            got = subprocess.run(
                [*H.prefix(0), sys.executable, "-c",
                 "import socket; print(socket.create_connection(('%s', 7999), 5).recv(2))"
                 % H.address(1)], capture_output=True, text=True, timeout=20)
            assert got.stdout.strip() == "b'hi'", got.stderr
        finally:
            listen.kill()
            listen.wait()
        # this process reaches a host through the bridge; nothing else is on that subnet
        with pytest.raises(OSError):
            socket.create_connection((H.address(0), 7999), 0.5)
    assert _ours() == [] and H.bridge not in _bridges()


def test_hosts_refusals_are_one_line(capsys):
    for args, says in ((["--hosts", "0"], "--hosts must be between 1 and the 7 robots"),
                       (["--hosts", "8"], "--hosts must be between 1 and the 7 robots"),
                       (["--hosts", "2", "--router"], "--hosts makes a router on every host"),
                       (["--hosts", "2", "--transport", "loopback"],
                        "--hosts is not for --transport loopback")):
        assert main(["swarm", "triangle-7", "-q", *args]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err, err


@needs_hosts
@pytest.mark.slow
def test_three_hosts_through_routers_equal_polyform_run_and_repair_a_kill(hosts_cleaned):
    """triangle-7 on three hosts (robots 0-2, 3-4 and 5-6): lockstep equals the simulation;
    a 12-robot ring on three hosts, robot 4 (host 1, beside host 0's robot 3) killed: its
    neighbours, on two hosts, detect it through their routers and the ring recovers."""
    res = run_swarm("triangle-7", hosts=3, timeout=TIMEOUT)
    s = assert_equals_simulation(res, load_scenario("triangle-7"))
    t = s["transport"]
    assert t["hmac"] and t["mode"] == "client of its host's router (3 simulated hosts)"
    assert [e.rsplit(".", 1)[1] for e in t["endpoints"]] == ["1:7447", "2:7447", "3:7447"]
    assert _ours() == []
    res = run_swarm(ring_scenario(12, 3, 800), hosts=3, timeout=TIMEOUT,
                    faults=[parse_fault("kill", "4@250")])
    s = res.summary()
    _recovered(s)
    (ev,) = s["events"]
    assert ev["leave"] == 4 and ev["detected_by"] == [3, 5] and s["robots"] == 11


@needs_hosts
@pytest.mark.slow
def test_a_failed_swarm_on_hosts_leaves_no_namespace_or_process(hosts_cleaned):
    started = {}
    with pytest.raises(SwarmError, match="robot 3 failed"):
        run_swarm("triangle-7", hosts=2, timeout=TIMEOUT, robot_args={3: ["--rate", "-1"]},
                  on_start=started.update)
    assert _ours() == []
    pids = [*started["pids"].values(), *started["routers"]]
    assert len(pids) == 9
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


@needs_hosts
@pytest.mark.slow
def test_robots_by_hand_on_three_hosts_and_a_ground_station_equal_polyform_run(
        hosts_cleaned, tmp_path):
    """As a user deploys: a ``polyform router`` on each of three hosts (linked), each robot
    started by hand on its host as a client of that host's router, every message signed,
    and ``polyform ground`` on this side of the bridge: its result files are
    ``polyform run``'s to 1e-12."""
    from test_ground import end_all, ground, start_by_hand

    key = tmp_path / "swarm.key"
    key.write_text("0123456789abcdef0123456789abcdef")
    procs = []
    with SimulatedHosts(3) as H:
        try:
            procs += H.start_routers(tmp_path)
            g = ground("triangle-7", "lab3", [H.router(0)], out=tmp_path / "ground", key=key)
            procs.append(g)
            host = {i: i * 3 // 7 for i in range(7)}
            robots = start_by_hand("triangle-7", "lab3", lambda i: H.router(host[i]), range(7),
                                   prefix=lambda i: H.prefix(host[i]), key=key)
            procs += robots.values()
            out, err = g.communicate(timeout=TIMEOUT)
            assert g.returncode == 0, err
            s = json.loads(out)
            assert s["processes"] == 7 and s["transport"]["hmac"]
            for p in robots.values():
                assert p.wait(30) == 0, p.stderr.read()
        finally:
            end_all(procs)
    _same_as_run(s, tmp_path / "ground", tmp_path)


def _same_as_run(s: dict, written, tmp_path) -> None:
    """A ground station's summary ``s`` and the files it wrote in ``written`` are
    ``polyform run triangle-7``'s, to 1e-12."""
    assert main(["run", "triangle-7", "-q", "--out", str(tmp_path / "run")]) == 0
    ref = json.loads((tmp_path / "run" / "summary.json").read_text())
    for k in ("chains", "estimation_steps", "formation_converged_step", "robots"):
        assert s[k] == ref[k], k
    a, b = np.load(written / "result.npz"), np.load(tmp_path / "run" / "result.npz")
    for k in ("est.positions", "form.positions", "form.velocities", "est.estimate"):
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12, err_msg=k)


@needs_hosts
@pytest.mark.slow
def test_a_host_cut_off_for_less_than_the_silence_limit_resumes(hosts_cleaned):
    """Host 1 (robots 4 to 7 of a 12-robot ring on three hosts) cut off the bridge for 0.8 s
    at the anchor's instant 250, then mended: what was on the way waits in the sockets, no
    robot is taken as gone, and the lockstep run is still ``polyform run``'s."""
    made, state = {}, {"seen": 0, "cut": None}

    def progress(k):
        state["seen"] += k
        if state["seen"] >= 250 and state["cut"] is None:
            state["cut"] = state["seen"]
            H = made["hosts"]
            H.cut(1)
            threading.Timer(0.8, H.cut, (1, False)).start()

    sc = ring_scenario(12, 3, 600)
    res = run_swarm(sc, hosts=3, timeout=TIMEOUT, progress=progress, on_start=made.update)
    assert state["cut"] is not None
    s = assert_equals_simulation(res, sc)
    assert s["events"] == [] and s["robots"] == 12


def _certificates(d, addresses):
    """A certificate authority of the test's own, and one router certificate for every
    host address (openssl); the paths."""
    def run(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=d)

    run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", "ca.key", "-out", "ca.crt", "-days", "1", "-subj", "/CN=polyform test CA")
    run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", "router.key", "-out", "router.csr", "-subj", "/CN=polyform router")
    (d / "ext.cnf").write_text(
        "subjectAltName=" + ",".join(f"IP:{a}" for a in addresses) + "\n"
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\n")
    run("x509", "-req", "-in", "router.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "router.crt", "-days", "1", "-extfile", "ext.cnf")
    return d / "ca.crt", d / "router.crt", d / "router.key"


@needs_hosts
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl to make certificates")
def test_tls_between_three_hosts_with_certificates_the_test_makes(hosts_cleaned, tmp_path):
    """Routers on three hosts speaking TLS only, under a certificate authority the test
    makes; robots started by hand and the ground station trust that authority (no --key):
    the run is ``polyform run``'s; a plain TCP client is not let in."""
    from polyformation.errors import InputError
    from polyformation.runtime.transport import ZenohTransport
    from test_ground import end_all, start_by_hand

    procs = []
    with SimulatedHosts(3) as H:
        try:
            ca, crt, key = _certificates(tmp_path, [H.address(i) for i in range(3)])
            router_conf, client_conf = tmp_path / "router.json5", tmp_path / "client.json5"
            router_conf.write_text(json.dumps({"transport": {"link": {"tls": {
                "listen_private_key": str(key), "listen_certificate": str(crt),
                "root_ca_certificate": str(ca)}}}}))
            client_conf.write_text(json.dumps({"mode": "client", "transport": {"link": {
                "tls": {"root_ca_certificate": str(ca)}}}}))
            procs += H.start_routers(tmp_path, zenoh_config=router_conf, proto="tls")
            assert H.router(0).startswith("tls/")
            with pytest.raises(InputError, match="Unable to connect"):
                ZenohTransport(None, [f"tcp/{H.address(0)}:7447"])
            g = subprocess.Popen(
                [*PY, "ground", "triangle-7", "--swarm", "tls3", "--json", "-q", "--timeout",
                 str(TIMEOUT), "--connect", H.router(0), "--zenoh-config", str(client_conf),
                 "--out", str(tmp_path / "ground")],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, start_new_session=True)
            procs.append(g)
            host = {i: i * 3 // 7 for i in range(7)}
            robots = start_by_hand("triangle-7", "tls3", lambda i: H.router(host[i]), range(7),
                                   {i: ["--zenoh-config", str(client_conf)] for i in range(7)},
                                   prefix=lambda i: H.prefix(host[i]))
            procs += robots.values()
            out, err = g.communicate(timeout=TIMEOUT)
            assert g.returncode == 0, err
            s = json.loads(out)
            for p in robots.values():
                assert p.wait(30) == 0, p.stderr.read()
        finally:
            end_all(procs)
    assert s["processes"] == 7 and not s["transport"]["hmac"]
    assert s["transport"]["mode"] == "config file"
    _same_as_run(s, tmp_path / "ground", tmp_path)
