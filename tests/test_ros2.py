"""ROS 2 on the wire (``runtime.ros2``): what a node of rmw_zenoh_cpp would see, checked
against its format with zenoh-python and rosbags: data keys, CDR payloads that rosbags
decodes, attachments (sequence number, source time, GID as zenoh serializes them),
liveliness tokens, a std_srvs/srv/Trigger service answered; and a swarm whose ground
station publishes its robots and lands when asked."""

import json
import time

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros2 extra")
pytest.importorskip("xxhash", reason="the ros2 extra")
zenoh = pytest.importorskip("zenoh", reason="the zenoh extra")

from polyformation.runtime.ros2 import (POSE, QOS, STRING, TRIGGER, Ros2Bridge,  # noqa: E402
                                        attachment, dds_type, read_attachment, type_hash,
                                        typestore)
from polyformation.runtime.transport import free_ports, open_session  # noqa: E402


def _pair():
    """Two Zenoh sessions on loopback, the second connected to the first."""
    ep = f"tcp/127.0.0.1:{free_ports(1)[0]}"
    a = open_session(ep, [])
    b = open_session(None, [ep])
    return a, b


def _tokens(session, timeout=5.0):
    end, got = time.monotonic() + timeout, set()
    while time.monotonic() < end:
        got = {str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/**", timeout=1.0)
               if r.ok is not None}
        if got:
            return got
        time.sleep(0.1)
    return got


def _call(session, key, seq=1, gid=bytes(range(16))):
    """A Trigger request as rmw_zenoh's client sends it: the reply's response and attachment."""
    ts = typestore()
    req = bytes(ts.serialize_cdr(ts.types["std_srvs/srv/Trigger_Request"](
        structure_needs_at_least_one_field=0), "std_srvs/srv/Trigger_Request"))
    replies = list(session.get(key, payload=req, attachment=attachment(seq, time.time_ns(), gid),
                               timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is not None
    r = replies[0].ok
    return (ts.deserialize_cdr(r.payload.to_bytes(), "std_srvs/srv/Trigger_Response"),
            read_attachment(r.attachment.to_bytes()))


def test_the_hashes_are_rep_2011s():
    # (the chatter topic's hash, as every rmw_zenoh example shows it; the Trigger service's,
    # from its description with request, response and event messages, rosidl's way)
    assert type_hash(STRING).endswith("df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert type_hash(TRIGGER).endswith("eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f")
    assert dds_type(TRIGGER) == "std_srvs::srv::dds_::Trigger_"


def test_the_attachment_is_what_zenoh_serializes():
    from zenoh.ext import Int64, z_deserialize, z_serialize

    gid = bytes(range(16))
    att = attachment(42, 1_700_000_000_123_456_789, gid)
    assert att == z_serialize((Int64(42), Int64(1_700_000_000_123_456_789), gid)).to_bytes()
    seq, ts, back = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(att))
    assert (int(seq), int(ts), back) == (42, 1_700_000_000_123_456_789, gid)
    assert read_attachment(att) == (42, 1_700_000_000_123_456_789, gid)


def test_a_bridge_publishes_poses_and_counts_and_answers_land_and_start():
    import xxhash

    a, b = _pair()
    got = []
    sub = b.declare_subscriber("0/polyform/**", lambda s: got.append(
        (str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes())))
    bridge = Ros2Bridge(a, "/polyform", max_rate=1e9, wait=True)
    try:
        tokens = _tokens(b)
        zid = str(a.info.zid())
        node = f"@ros2_lv/0/{zid}/0/0/NN/%/%polyform/polyform"
        assert node in tokens
        time.sleep(0.5)
        q = np.array([[0.0, 1.0], [2.0, 3.5], [np.nan, np.nan]])
        bridge.frame("formation", 0, 0.1, q)
        bridge.frame("formation", 1, 0.1, q + 1.0)
        bridge.event({"kind": "estimate", "t": 1.0, "chain": [0, 2], "robots": 2, "estimate": 2})
        end = time.monotonic() + 5
        while time.monotonic() < end and len(got) < 5:
            time.sleep(0.05)
        ts = typestore()
        pose_key = f"0/polyform/robot1/pose/{dds_type(POSE)}/{type_hash(POSE)}"
        poses = [(p, att) for k, p, att in got if k == pose_key]
        assert len(poses) == 2 and not any("robot2" in k for k, _, _ in got)  # (NaN: none)
        tokens = _tokens(b)
        mp = [t for t in tokens if "/MP/" in t and "%polyform%robot1%pose" in t]
        assert mp == [f"@ros2_lv/0/{zid}/0/{mp[0].split('/')[4]}/MP/%/%polyform/polyform/"
                      f"%polyform%robot1%pose/{dds_type(POSE)}/{type_hash(POSE)}/{QOS}"]
        h = xxhash.xxh3_128_intdigest(mp[0].encode())
        gid = (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")
        for j, (payload, att) in enumerate(poses):
            assert payload[:4] == b"\x00\x01\x00\x00"  # CDR, little endian
            msg = ts.deserialize_cdr(payload, POSE)
            assert msg.header.frame_id == "world"
            assert (msg.pose.position.x, msg.pose.position.y) == (2.0 + j, 3.5 + j)
            seq, stamp, g = read_attachment(att)
            assert seq == j + 1 and g == gid and abs(stamp - time.time_ns()) < 10e9
            assert msg.header.stamp.sec == stamp // 10**9 or abs(
                msg.header.stamp.sec - stamp // 10**9) <= 1
        est = [p for k, p, _ in got if k.startswith("0/polyform/estimates/")]
        assert ts.deserialize_cdr(est[0], STRING).data == '{"chain": [0, 2], "robots": 2, "estimate": 2}'
        land = f"0/polyform/land/{dds_type(TRIGGER)}/{type_hash(TRIGGER)}"
        assert any("/SS/" in t and "%polyform%land" in t for t in tokens)
        assert not bridge.stop_requested()
        resp, (seq, _, g) = _call(b, land, seq=5)
        assert (resp.success, resp.message, seq, g) == (True, "landing", 5, bytes(range(16)))
        assert bridge.stop_requested() and _call(b, land)[0].message == "already landing"
        start = f"0/polyform/start/{dds_type(TRIGGER)}/{type_hash(TRIGGER)}"
        assert _call(b, start)[0].message == "started" and bridge.wait_start(1.0)
    finally:
        bridge.close()
        sub.undeclare()
    end = time.monotonic() + 5  # it leaves the graph (the tokens' going takes a moment)
    while time.monotonic() < end and any(zid in t for t in _tokens(b, 0.5)):
        time.sleep(0.1)
    assert not any(zid in t for t in _tokens(b, 0.5))
    b.close(), a.close()


@pytest.mark.slow
def test_a_swarm_ground_station_speaks_ros2_and_lands_when_asked():
    """``polyform swarm --ros2 /polyform``: the ground station publishes each robot's pose as
    its robots said it, the counts, and ``land`` stops every robot a few instants on."""
    import threading

    from polyformation.runtime.launcher import run_swarm

    got, box = [], {}

    def on_start(info):
        s = open_session(None, [info["endpoints"][-1]])
        box["s"] = s
        box["sub"] = s.declare_subscriber("0/polyform/**", lambda x: got.append(
            (str(x.key_expr), x.payload.to_bytes())))

    def land_after_counts():
        end = time.monotonic() + 120
        while time.monotonic() < end and sum("/estimates/" in k for k, _ in got) < 3:
            time.sleep(0.05)
        time.sleep(0.5)  # (the switch follows the last count)
        box["land"] = _call(box["s"], f"0/polyform/land/{dds_type(TRIGGER)}/"
                            f"{type_hash(TRIGGER)}")
    th = threading.Thread(target=land_after_counts, daemon=True)
    th.start()
    try:
        res = run_swarm("triangle-7", ros2="/polyform", on_start=on_start, timeout=180)
    finally:
        th.join(10)
        if "s" in box:
            box["sub"].undeclare()
            box["s"].close()
    assert box["land"][0].success
    run = res.result
    assert run.formation.steps < 1500  # it stopped when told, before its 1,500 steps
    ts = typestore()
    counts = sorted(json.loads(ts.deserialize_cdr(p, STRING).data)["estimate"]
                    for k, p in got if "/estimates/" in k)
    assert counts == [2, 2, 3]
    poses = [(int(k.split("/")[2][5:]), ts.deserialize_cdr(p, POSE)) for k, p in got
             if "/pose/" in k]
    assert {r for r, _ in poses} == set(range(7)) and len(poses) >= 7 * 5
    for r, m in poses:  # where the robot was at some instant of the run
        xy = np.array([m.pose.position.x, m.pose.position.y])
        assert np.isclose(run.positions[:, r], xy, atol=1e-9).all(axis=1).any(), r


def test_a_flight_waits_for_start_and_lands_when_asked():
    """``fly --ros2 NS --wait-start``: nothing flies until ``NS/start``; ``NS/land`` in the
    formation ends the robot program at the next instant, and the drones hover and land."""
    import threading

    from polyformation.runtime.flight import fly
    from polyformation.viz.live import Watched

    a, b = _pair()
    got = []
    sub = b.declare_subscriber("0/cf/**", lambda s: got.append(str(s.key_expr)))
    bridge = Ros2Bridge(a, "/cf", wait=True)
    land = f"0/cf/land/{dds_type(TRIGGER)}/{type_hash(TRIGGER)}"

    class Asks:  # calls land at the formation's fifth instant, as a ROS 2 client would
        def frame(self, phase, k, *a, **kw):
            if phase == "formation" and k == 5:
                self.answer = _call(b, land)[0]

        def event(self, e):
            pass
    asks, box = Asks(), {}
    th = threading.Thread(target=lambda: box.update(res=fly("crazyflie-7", progress=Watched(
        None, [bridge, asks]))), daemon=True)
    try:
        th.start()
        time.sleep(1.5)
        assert th.is_alive() and not [k for k in got if "/pose/" in k]  # on the ground
        start = f"0/cf/start/{dds_type(TRIGGER)}/{type_hash(TRIGGER)}"
        assert _call(b, start)[0].message == "started"
        th.join(60)
        res = box["res"]
        assert asks.answer.success and asks.answer.message == "landing"
        # asked while instant 5 flew: the program ends at the next instant
        assert res.run.formation.steps == 6
        full = fly("crazyflie-7")
        assert full.run.formation.steps > 5
        log = res.log
        assert log["phase"][-1] == full.log["phase"][-1]  # (landed the normal way)
        np.testing.assert_allclose(log["ref"][-1, :, 2], 0.0, atol=1e-12)
        poses = {k.split("/")[2] for k in got if "/pose/" in k}
        assert poses == {f"robot{i}" for i in range(7)}
        assert sum("/estimates/" in k for k in got) == 0  # (a flight's counts: at its end)
        bridge.finish(res)
        time.sleep(0.3)
        assert sum("/estimates/" in k for k in got) == 3
    finally:
        bridge.close()
        sub.undeclare()
        b.close(), a.close()


@pytest.mark.slow
def test_a_robot_process_publishes_its_own_pose_on_its_own_session():
    """``polyform robot --ros2 NS``: robot 3's node (``polyform_robot3``) publishes robot 3's
    pose only, where the swarm's result has robot 3, and the counts it hears."""
    from polyformation.runtime.launcher import run_swarm

    got, box = [], {}

    def on_start(info):
        s = open_session(None, [info["endpoints"][3]])  # robot 3's own endpoint
        box["s"] = s
        box["sub"] = s.declare_subscriber("0/polyform/**", lambda x: got.append(
            (str(x.key_expr), x.payload.to_bytes())))
        end = time.monotonic() + 30
        while time.monotonic() < end and not box.get("tokens"):
            box["tokens"] = {t for t in _tokens(s, 0.5) if "polyform_robot3" in t}
    try:
        res = run_swarm("triangle-7", robot_args={3: ["--ros2", "/polyform"]}, on_start=on_start,
                        timeout=180)
    finally:
        if "s" in box:
            box["sub"].undeclare()
            box["s"].close()
    assert any("/NN/" in t for t in box["tokens"])
    assert not any("/SS/" in t for t in box["tokens"])  # (no services: the swarm's are its own)
    ts = typestore()
    poses = [ts.deserialize_cdr(p, POSE) for k, p in got if "/pose/" in k]
    assert {k.split("/")[2] for k, _ in got if "/pose/" in k} == {"robot3"} and len(poses) >= 5
    run = res.result
    for m in poses:
        xy = np.array([m.pose.position.x, m.pose.position.y])
        assert np.isclose(run.positions[:, 3], xy, atol=1e-9).all(axis=1).any()
    counts = sorted(json.loads(ts.deserialize_cdr(p, STRING).data)["estimate"]
                    for k, p in got if "/estimates/" in k)
    assert counts == [2, 2, 3]


def test_land_asked_during_the_estimation_lands_every_drone_and_says_so():
    """``land`` before the counts are in: nothing to form, so every drone lands straight down
    and the flight ends with one line naming the instant (``fly`` exits 1)."""
    from polyformation.runtime.body import BodyError
    from polyformation.runtime.flight import fly
    from polyformation.viz.live import Watched

    a, b = _pair()
    bridge = Ros2Bridge(a, "/cf")
    try:
        bridge._land()  # (as the service does when called)
        with pytest.raises(BodyError, match=r"asked to land during the estimation \(instant 0\)"):
            fly("crazyflie-7", progress=Watched(None, [bridge]))
    finally:
        bridge.close()
        b.close(), a.close()
