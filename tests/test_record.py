"""Recordings in the field's formats (``viz.record``, ``polyform export``, ``run --record``):
the MCAP file read back with ``mcap`` and its protobuf decoder, the ROS 2 bag with ``rosbags``,
each equal to the result's arrays to 1e-6; the vertex errors against the engine's own; bad
input refused in one line."""

import json

import numpy as np
import pytest

from polyformation.sim.simulation import load_run, run_scenario
from polyformation.viz.record import (POINT, read_points, recording_frames, write_mcap,
                                     write_rosbag2)

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
pytest.importorskip("rosbags", reason="the ros2 extra (rosbags) is not installed")


def _mcap(path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message in reader.iter_messages():
            out.setdefault(channel.topic, []).append((schema, channel, message))
    dec = DecoderFactory()
    decoded = {}
    for topic, items in out.items():
        rows = []
        for schema, channel, message in items:
            if channel.message_encoding == "json":
                rows.append((message.log_time, json.loads(message.data)))
            else:
                rows.append((message.log_time,
                             dec.decoder_for(channel.message_encoding, schema)(message.data)))
        decoded[topic] = rows
    return decoded


@pytest.fixture(scope="module")
def mission():
    # a mission with a crash: the ring changes, a robot is marked gone, an event is logged
    return run_scenario("triangle-7", perturbations={
        "max_speed": 0.5, "crashes": [{"robot": 3, "step": 100}], "silence_timeout": 20})


def test_the_vertex_errors_are_the_engines():
    res = run_scenario("triangle-7")
    f = recording_frames(res)
    form = np.asarray(f["phase"]) == "formation"
    np.testing.assert_allclose(np.array(f["errors"])[form], res.vertex_errors, atol=1e-12)


def test_mcap_of_a_mission_reads_back_equal(mission, tmp_path):
    path = write_mcap(mission, tmp_path / "m.mcap")
    got = _mcap(path)
    assert set(got) == {"/robots", "/scene", "/ring", "/formation", "/estimates", "/log"}
    t, pos = mission.time, mission.positions[:, 0]
    poses = got["/robots"]
    assert [lt for lt, _ in poses] == [int(round(x * 1e9)) for x in t]
    back = np.array([read_points(msg.data) for _, msg in poses])
    np.testing.assert_allclose(back, recording_frames(mission)["positions"], atol=1e-6)
    assert np.allclose(back[np.isfinite(pos)].reshape(-1), pos[np.isfinite(pos)], atol=1e-6)
    # the crashed robot is grey once it is gone; the ring and the ghost are drawn
    rgba = np.frombuffer(poses[-1][1].data, dtype=POINT)
    grey = (rgba["red"] == rgba["green"]) & (rgba["green"] == rgba["blue"])
    assert grey.tolist() == [i == 3 for i in range(7)]
    assert rgba["red"][mission.vertices[0]] > 200 and rgba["blue"][1] > 150  # anchor, robot
    last = got["/scene"][-1][1].entities[0]
    assert len(last.lines) == 2 and len(last.lines[0].points) == 6
    assert got["/scene"][-1][0] == poses[-1][0]  # the last frame's scene is sent
    est = [m for _, m in got["/estimates"]]
    assert sorted(e["estimate"] for e in est) == sorted(
        e["estimate"] for e in mission.estimates if e["run"] == 0)
    assert any("removed from the ring" in m.message for _, m in got["/log"])
    # the ring: at the start, and again once robot 3 is removed (before that frame's robots)
    rings = got["/ring"]
    assert rings[0][0] == 0 and rings[0][1]["order"] == list(range(7))
    last_ring = rings[-1][1]
    assert 3 not in last_ring["order"] and last_ring["roles"][3] == "out"
    assert last_ring["order"] == mission.order and last_ring["vertices"] == mission.vertices
    np.testing.assert_allclose(last_ring["target"], recording_frames(mission)["targets"][-1])
    final = got["/formation"][-1][1]
    assert final["phase"] == "formation" and final["max_vertex_error"] < 1e-2


def test_rosbag2_of_a_run_reads_back_equal(tmp_path):
    from rosbags.highlevel import AnyReader

    res = run_scenario("triangle-7")
    bag = write_rosbag2(res, tmp_path / "bag")
    poses, ests = {}, []
    with AnyReader([bag]) as reader:
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/estimates":
                ests.append(json.loads(msg.data))
            else:
                poses.setdefault(conn.topic, []).append(
                    (stamp, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                     msg.pose.position.x, msg.pose.position.y))
    assert sorted(poses) == sorted(f"/robot{i}/pose" for i in range(7))
    for i in range(7):
        rows = np.array(poses[f"/robot{i}/pose"], dtype=float)
        assert (rows[:, 0] == rows[:, 1]).all()  # bag time = header stamp
        np.testing.assert_allclose(rows[:, 0] / 1e9, res.time, atol=1e-9)
        np.testing.assert_allclose(rows[:, 2:], res.positions[:, i], atol=1e-6)
    assert sorted(e["estimate"] for e in ests) == sorted(res.estimation.estimate.tolist())


def test_polyform_export_and_run_record(tmp_path, capsys):
    from polyformation.cli import main

    run_dir = tmp_path / "run"
    assert main(["run", "triangle-7", "--out", str(run_dir), "--quiet",
                 "--record", str(tmp_path / "live.mcap")]) == 0
    capsys.readouterr()
    assert main(["export", str(run_dir), "--format", "mcap", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "run.mcap" in out
    a, b = _mcap(run_dir / "run.mcap"), _mcap(tmp_path / "live.mcap")
    assert [lt for lt, _ in a["/robots"]] == [lt for lt, _ in b["/robots"]]
    res = load_run(run_dir)
    back = np.array([read_points(m.data) for _, m in a["/robots"]])
    np.testing.assert_allclose(back, res.positions, atol=1e-6)
    assert main(["export", str(run_dir), "--format", "rosbag2", "--quiet"]) == 0
    assert (run_dir / "rosbag2" / "metadata.yaml").exists()
    # refused in one line each: a second bag where one is, an unknown format, no folder
    for args, words in ((["export", str(run_dir), "--format", "rosbag2"], "exists"),
                        (["export", str(run_dir), "--format", "bag"], "mcap or rosbag2"),
                        (["export", str(tmp_path / "nope"), "--format", "mcap"],
                         "not a run folder")):
        capsys.readouterr()
        assert main(args) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err


def test_the_foxglove_layout_shows_the_channels_a_recording_has(tmp_path):
    """docs/foxglove/polyformation-layout.json: every topic it names is one a recording
    writes, and the plotted field is in the channel's schema."""
    from pathlib import Path

    from polyformation.viz.channels import _FORMATION_SCHEMA

    layout = json.loads((Path(__file__).parent.parent / "docs" / "foxglove"
                         / "polyformation-layout.json").read_text())
    got = _mcap(write_mcap(run_scenario("triangle-7"), tmp_path / "r.mcap"))
    panels = layout["configById"]
    named = set(panels["3D!polyform"]["topics"])
    named |= {panels["RosOut!log"]["topicToRender"], panels["RawMessages!estimates"]["topicPath"]}
    for p in panels["Plot!vertexerror"]["paths"]:
        topic, field = p["value"].split(".", 1)
        named.add(topic)
        assert field in _FORMATION_SCHEMA["properties"]
    assert named <= set(got), named - set(got)

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_a_flight_records_its_setpoints_and_flown_positions_on_its_clock(tmp_path, capsys):
    from polyformation.cli import main
    from polyformation.runtime.flight import fly

    path = tmp_path / "flight.mcap"
    assert main(["fly", "crazyflie-7", "--record", str(path), "--quiet"]) == 0
    assert "wrote the recording" in capsys.readouterr().out
    got = _mcap(path)
    res = fly("crazyflie-7")  # the kinematic body: the same flight again
    log = res.log
    sp = got["/flight/setpoints"]
    assert [lt for lt, _ in sp] == [int(round(t * 1e9)) for t in log["t"]]
    np.testing.assert_allclose(np.array([np.frombuffer(m.data, dtype=POINT)["z"]
                                         for _, m in sp]), log["ref"][..., 2], atol=1e-9)
    flown = np.array([[np.frombuffer(m.data, dtype=POINT)[c] for c in "xy"]
                      for _, m in got["/flight/flown"]]).transpose(0, 2, 1)
    np.testing.assert_allclose(flown, log["flown"][..., :2], atol=1e-9)
    # the program's frames on the flight's clock: the estimation starts after the takeoff
    robots = got["/robots"]
    start = (robots[0][0] / 1e9)
    assert 0 < start < log["t"][-1]
    np.testing.assert_allclose([lt / 1e9 - start for lt, _ in robots], res.run.time, atol=1e-9)
    np.testing.assert_allclose(np.array([read_points(m.data) for _, m in robots]),
                               res.run.positions, atol=1e-6)
    phases = [m.message for _, m in got["/log"] if m.message.startswith("flight: ")]
    assert phases[:3] == ["flight: ground", "flight: takeoff", "flight: hover"]
    assert "flight: land" in phases


def _decoder(sdk_type):
    """A protobuf decoder of a foxglove message type, from the SDK's own schema."""
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    s = sdk_type.get_schema()
    return DecoderFactory().decoder_for("protobuf", Schema(id=1, name=s.name, encoding=s.encoding,
                                                           data=s.data))


def test_encoded_point_clouds_and_scenes_are_the_sdks():
    from foxglove import messages as m

    from polyformation.viz.encode import (CloudEncoder, SceneEncoder, packed, timestamp_field,
                                          timestamp_fields)

    rng = np.random.default_rng(5)
    stamps = [0, 1, 127, 128, 16383, 16384, 999_999_999, 10**9, 10**9 + 1, 2**31 * 10**9 + 7,
              int(rng.integers(0, 10**12))]
    assert timestamp_fields(stamps) == [timestamp_field(s) for s in stamps]
    for s in stamps:  # the SDK's own Timestamp, as the first field of a message
        sdk = m.Log(timestamp=m.Timestamp(s // 10**9, s % 10**9)).encode()
        assert sdk.startswith(timestamp_field(s)) or (s == 0 and sdk == b"")
    enc = CloudEncoder(m)
    xyz = rng.uniform(-3, 3, (4, 9, 3))
    rgba = np.array([10, 20, 30, 255], dtype=np.uint8)
    raw = packed(xyz, rgba)
    mine = enc.encode_all(stamps[1:5], raw)
    for ns, r, b, want in zip(stamps[1:5], raw, mine, xyz):
        sdk = m.PointCloud(timestamp=m.Timestamp(ns // 10**9, ns % 10**9), frame_id="world",
                           point_stride=POINT.itemsize, fields=enc.fields, data=r.tobytes(),
                           pose=enc.pose).encode()
        assert b == sdk == enc.encode(ns, r.tobytes())
        pts = np.frombuffer(_decoder(m.PointCloud)(b).data, dtype=POINT)
        assert np.array_equal(np.stack([pts[k] for k in "xyz"], axis=1), want)
        assert np.array_equal(np.stack([pts[k] for k in ("red", "green", "blue", "alpha")],
                                       axis=1), np.broadcast_to(rgba, (9, 4)))
    line = {"type": m.LinePrimitiveLineType.LineLoop, "thickness": 0.02,
            "color": m.Color(r=0.5, g=0.5, b=0.5, a=0.8)}
    ghost = {"type": m.LinePrimitiveLineType.LineStrip, "thickness": 0.03}
    xy, corners = rng.uniform(-3, 3, (7, 2)), rng.uniform(-3, 3, (3, 2))

    def sdk_scene(ns, xy):
        return m.SceneUpdate(entities=[m.SceneEntity(
            timestamp=m.Timestamp(ns // 10**9, ns % 10**9), frame_id="world", id="swarm",
            lines=[m.LinePrimitive(**kw, points=[m.Point3(x=float(x), y=float(y), z=0.0)
                                                 for x, y in p])
                   for kw, p in ((line, xy), (ghost, corners))])]).encode()
    scene = SceneEncoder(m, [line, ghost])

    def mine(ns, xy):
        return scene.encode(ns, [scene.line(0, xy), scene.line(1, corners)])
    assert mine(1_500_000_000, xy) == sdk_scene(1_500_000_000, xy)
    xy[2] = 0.0  # (the SDK leaves a zero out, these bytes keep it: the same message)
    dec = _decoder(m.SceneUpdate)
    assert dec(mine(3, xy)) == dec(sdk_scene(3, xy)) != dec(mine(3, xy[1:]))
    assert dec(mine(3, xy[:0])) == dec(sdk_scene(3, xy[:0]))


def test_a_target_that_moves_goes_with_the_frames_formation_and_the_ring_once(tmp_path):
    """Frames whose first vertex robot moves (as a live view's or a swarm's target does):
    ``/ring`` at the first frame only, each later frame's ``/formation`` with the target
    placed there, each equal to ``placed``."""
    from polyformation.viz.record import placed, write_frames

    ring = {"order": [0, 1, 2], "vertices": [0, 1, 2], "r_star": [[-1, 0], [1, -1], [0, 1]]}
    frames = [{"t": 0.1 * k, "phase": "formation", "topology": ring,
               "q": np.array([[0.1 * k, 0.0], [1.0, 0.0], [0.0, 1.0]])} for k in range(5)]
    got = _mcap(write_frames(frames, [], tmp_path / "w.mcap"))
    assert [ns for ns, _ in got["/ring"]] == [0]
    np.testing.assert_allclose(got["/ring"][0][1]["target"], placed(frames[0]["q"], ring)[1])
    form = got["/formation"]
    assert "target" not in form[0][1] and all("target" in m for _, m in form[1:])
    for (ns, m), fr in zip(form[1:], frames[1:]):
        assert ns == int(round(fr["t"] * 1e9))
        np.testing.assert_allclose(m["target"], placed(fr["q"], ring)[1], atol=1e-15)
