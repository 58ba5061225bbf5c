"""A run or a mission in the field's recording formats: MCAP with Foxglove's messages
(``write_mcap``; extra ``live``: foxglove-sdk) and a ROS 2 bag (``write_rosbag2``; extra
``ros2``: rosbags), made from the result object after the run.

The MCAP file has these channels, one message per recorded frame (log time: the frame's time
from the start, in nanoseconds) unless said otherwise:

- ``/robots`` (``foxglove.PosesInFrame``, frame ``world``): every robot's position, in robot
  id order (a robot not in the ring yet: NaN);
- ``/scene`` (``foxglove.SceneUpdate``): the robots as spheres in their role's colour (the
  anchor red, vertex robots orange, the others blue; a robot gone from the ring grey), the
  ring's edges and the target polygon as a faint ghost;
- ``/formation`` (JSON): the phase and each vertex pair's error ``|(q_{s_j+1} - q_{s_j}) -
  r*_j|``, and their largest;
- ``/estimates`` (JSON): each chain's count when a vertex robot finishes it, at that time;
- ``/log`` (``foxglove.Log``): the same counts and the mission's events, as log lines.

The bag has one ``geometry_msgs/msg/PoseStamped`` topic per robot (``/robot<i>/pose``, frame
``world``; frames where the robot is not in the ring are left out) and ``/estimates``
(``std_msgs/msg/String``, the JSON above). Both read back with the field's own readers
(``mcap`` with ``mcap-protobuf-support``; ``rosbags.highlevel.AnyReader``); the tests compare
them with the result's arrays.

Examples
--------
>>> from polyformation.sim.simulation import run_scenario
>>> f = recording_frames(run_scenario("triangle-7"))
>>> f["positions"].shape[1:], sorted(f["events"][0])
((7, 2), ['chain', 'estimate', 'kind', 'robots', 't'])
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import atomic_target, check_writable_file
from .view import _frames_of, ring_roles

__all__ = ["recording_frames", "write_mcap", "write_rosbag2", "check_recording"]

#: Role colours (RGBA): as the viewer draws them.
COLOURS = {"anchor": (0.84, 0.15, 0.16, 1.0), "vertex": (1.0, 0.5, 0.05, 1.0),
           "robot": (0.12, 0.47, 0.71, 1.0), "gone": (0.6, 0.6, 0.6, 1.0)}


def recording_frames(result) -> dict:
    """What a recording holds, from a ``RunResult`` or a ``MissionResult`` (its run 0): per
    frame the time, phase, positions ``(T, n, 2)``, ring (order, vertex robots), target polygon,
    the robots gone, each vertex pair's error; and the counts and events in time order.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> f = recording_frames(run_scenario("triangle-7"))
    >>> float(f["errors"][-1].max()) < 1e-3, f["events"][0]["kind"]
    (True, 'estimate')
    """
    idx = np.arange(result.time.size)
    pos, rings, targets, gone = _frames_of(result, idx)
    errors = []
    for k, (order, verts) in enumerate(rings):
        q, t = pos[k], np.asarray(targets[k], dtype=float)
        v = [int(x) for x in verts]
        errors.append(np.array([np.linalg.norm((q[v[(j + 1) % len(v)]] - q[v[j]])
                                               - (t[(j + 1) % len(v)] - t[j]))
                                for j in range(len(v))]))
    return {"t": np.asarray(result.time, dtype=float), "phase": [str(p) for p in result.phase],
            "positions": np.asarray(pos, dtype=float), "rings": rings, "targets": targets,
            "gone": gone, "errors": errors, "events": _events(result)}


def _events(result) -> list[dict]:
    """The counts (and a mission's events) with their time, in time order."""
    out = []
    if hasattr(result, "frame_ring"):  # a mission
        for e in result.estimates:
            if e["run"] == 0:
                out.append({"kind": "estimate", "t": e["stopped"] * result.dt,
                            "chain": list(e["chain"]), "robots": e["robots"],
                            "estimate": e["estimate"]})
        for ev in result.events:
            out.append({"kind": "event", "t": float(ev.get("time", ev["instant"] * result.dt)),
                        "what": str(ev.get("what", ""))})
    elif result.estimation is not None:
        est, ring = result.estimation, result.ring
        for j, size in enumerate(ring.chain_sizes):
            out.append({"kind": "estimate", "t": float(est.stopped_step[j] * est.dt),
                        "chain": [int(ring.vertices[j]), int(ring.vertices[(j + 1) % ring.m])],
                        "robots": int(size), "estimate": int(est.estimate[j])})
    return sorted(out, key=lambda e: e["t"])


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _require(module: str, extra: str, what: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(f"{what} needs the {extra} extra: pip install "
                         f"'polyformation[{extra}]'") from None


def check_recording(path) -> Path:
    """Refuse, before any work, an MCAP recording that cannot be made: a name not ending in
    ``.mcap``, a folder that cannot be written, or the live extra missing (one line each).

    Examples
    --------
    >>> check_recording("run.csv")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: a recording is an MCAP file: give a name ending in .mcap, got run.csv
    """
    path = Path(path)
    if path.suffix != ".mcap":
        raise InputError(f"a recording is an MCAP file: give a name ending in .mcap, got {path}")
    _require("foxglove", "live", "an MCAP recording")
    return check_writable_file(path)


def write_mcap(result, path) -> Path:
    """Write ``result`` as an MCAP file of Foxglove messages (module doc); returns the path.

    Examples
    --------
    >>> import tempfile, os
    >>> from polyformation.sim.simulation import run_scenario
    >>> p = write_mcap(run_scenario("triangle-7"), os.path.join(tempfile.mkdtemp(), "r.mcap"))
    >>> p.stat().st_size > 0  # doctest: +SKIP
    True
    """
    foxglove = _require("foxglove", "live", "an MCAP recording")
    from foxglove import channels as ch

    f = recording_frames(result)
    path = Path(path)
    with atomic_target(path) as tmp:
        ctx = foxglove.Context()
        writer = foxglove.open_mcap(str(tmp), allow_overwrite=True, context=ctx)
        try:
            out = {"poses": ch.PosesInFrameChannel("/robots", context=ctx),
                   "scene": ch.SceneUpdateChannel("/scene", context=ctx),
                   "log": ch.LogChannel("/log", context=ctx),
                   "formation": foxglove.Channel("/formation", context=ctx,
                                                 schema=_FORMATION_SCHEMA),
                   "estimates": foxglove.Channel("/estimates", context=ctx,
                                                 schema=_ESTIMATE_SCHEMA)}
            _log_frames(f, out)
        finally:
            writer.close()
    return path


_FORMATION_SCHEMA = {"type": "object", "properties": {
    "phase": {"type": "string"}, "vertex_errors": {"type": "array", "items": {"type": "number"}},
    "max_vertex_error": {"type": "number"}}}
_ESTIMATE_SCHEMA = {"type": "object", "properties": {
    "chain": {"type": "array", "items": {"type": "integer"}}, "robots": {"type": "integer"},
    "estimate": {"type": "integer"}}}


def _log_frames(f: dict, out: dict) -> None:
    from foxglove import messages as m

    events = list(f["events"])
    for k, t in enumerate(f["t"]):
        ns = _ns(float(t))
        while events and events[0]["t"] <= t:
            e = events.pop(0)
            _log_event(e, out, m)
        stamp = m.Timestamp(ns // 10**9, ns % 10**9)
        q = f["positions"][k]
        out["poses"].log(m.PosesInFrame(timestamp=stamp, frame_id="world", poses=[
            m.Pose(position=m.Vector3(x=float(x), y=float(y), z=0.0),
                   orientation=m.Quaternion(w=1.0)) for x, y in q]), log_time=ns)
        out["scene"].log(_scene(f, k, stamp, m), log_time=ns)
        err = f["errors"][k]
        out["formation"].log({"phase": f["phase"][k], "vertex_errors": _finite(err),
                              "max_vertex_error": _finite([float(np.max(err))])[0]},
                             log_time=ns)
    for e in events:  # (after the last frame)
        _log_event(e, out, m)


def _finite(xs) -> list:
    return [float(x) if math.isfinite(x) else None for x in xs]


def _log_event(e: dict, out: dict, m) -> None:
    ns = _ns(e["t"])
    stamp = m.Timestamp(ns // 10**9, ns % 10**9)
    if e["kind"] == "estimate":
        out["estimates"].log({k: e[k] for k in ("chain", "robots", "estimate")}, log_time=ns)
        text = f"chain {e['chain'][0]} -> {e['chain'][1]} counted: {e['estimate']} robots"
        if e["estimate"] != e["robots"]:
            text += f" (it has {e['robots']})"
    else:
        text = e["what"]
    out["log"].log(m.Log(timestamp=stamp, level=m.LogLevel.Info, message=text,
                         name="polyformation"), log_time=ns)


def _scene(f: dict, k: int, stamp, m):
    """Frame k as a scene: robots by role, the ring's edges, the target polygon's ghost."""
    order, verts = f["rings"][k]
    q, gone = f["positions"][k], f["gone"][k]
    roles, _ = ring_roles(order, verts, q.shape[0])

    def pose(x, y):
        return m.Pose(position=m.Vector3(x=float(x), y=float(y), z=0.0),
                      orientation=m.Quaternion(w=1.0))

    def colour(c):
        return m.Color(r=c[0], g=c[1], b=c[2], a=c[3])

    spheres = [m.SpherePrimitive(pose=pose(*q[i]), size=m.Vector3(x=0.15, y=0.15, z=0.15),
                                 color=colour(COLOURS["gone" if gone[i] else roles[i]]))
               for i in range(q.shape[0]) if np.isfinite(q[i]).all()
               and (roles[i] != "out" or gone[i])]
    loop = m.LinePrimitiveLineType.LineLoop
    ring = m.LinePrimitive(type=loop, thickness=0.02, color=colour((0.5, 0.5, 0.5, 0.8)),
                           points=[m.Point3(x=float(q[r, 0]), y=float(q[r, 1]), z=0.0)
                                   for r in order if np.isfinite(q[r]).all()])
    ghost = m.LinePrimitive(type=loop, thickness=0.03, color=colour((0.2, 0.6, 0.2, 0.35)),
                            points=[m.Point3(x=float(x), y=float(y), z=0.0)
                                    for x, y in np.asarray(f["targets"][k], dtype=float)])
    return m.SceneUpdate(entities=[m.SceneEntity(timestamp=stamp, frame_id="world",
                                                 id="swarm", spheres=spheres,
                                                 lines=[ring, ghost])])


def write_rosbag2(result, path, storage: str = "mcap") -> Path:
    """Write ``result`` as a ROS 2 bag folder (module doc; ``storage``: ``mcap``, ROS 2's
    default since Iron, or ``sqlite3``); returns the folder.

    Examples
    --------
    >>> import tempfile, os
    >>> from polyformation.sim.simulation import run_scenario
    >>> p = write_rosbag2(run_scenario("triangle-7"), os.path.join(tempfile.mkdtemp(), "bag"))
    >>> sorted(x.suffix for x in p.iterdir())  # doctest: +SKIP
    ['.mcap', '.yaml']
    """
    _require("rosbags", "ros2", "a rosbag2 recording")
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    if storage not in ("mcap", "sqlite3"):
        raise InputError(f"rosbag2 storage must be mcap or sqlite3, got {storage!r}")
    path = Path(path)
    if path.exists():
        raise InputError(f"{path} exists: a rosbag2 recording is a new folder")
    ts = get_typestore(Stores.ROS2_JAZZY)
    Pose, Stamped = ts.types["geometry_msgs/msg/Pose"], ts.types["geometry_msgs/msg/PoseStamped"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    Point, Quat = ts.types["geometry_msgs/msg/Point"], ts.types["geometry_msgs/msg/Quaternion"]
    String = ts.types["std_msgs/msg/String"]
    f = recording_frames(result)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = [w.add_connection(f"/robot{i}/pose", Stamped.__msgtype__, typestore=ts)
                 for i in range(f["positions"].shape[1])]
        est = w.add_connection("/estimates", String.__msgtype__, typestore=ts)
        for k, t in enumerate(f["t"]):
            ns = _ns(float(t))
            header = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="world")
            for i, (x, y) in enumerate(f["positions"][k]):
                if np.isfinite(x) and np.isfinite(y):
                    msg = Stamped(header=header, pose=Pose(
                        position=Point(x=float(x), y=float(y), z=0.0),
                        orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)))
                    w.write(conns[i], ns, ts.serialize_cdr(msg, Stamped.__msgtype__))
        for e in f["events"]:
            if e["kind"] == "estimate":
                data = json.dumps({k: e[k] for k in ("chain", "robots", "estimate")})
                w.write(est, _ns(e["t"]), ts.serialize_cdr(String(data=data),
                                                           String.__msgtype__))
    return path
