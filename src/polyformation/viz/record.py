"""A run or a mission in the field's recording formats: MCAP with Foxglove's messages
(``write_mcap``; extra ``live``: foxglove-sdk) and a ROS 2 bag (``write_rosbag2``; extra
``ros2``: rosbags), made from the result object after the run.

The MCAP file has these channels, one message per recorded frame (log time: the frame's time
from the start, in nanoseconds) unless said otherwise:

- ``/robots`` (``foxglove.PointCloud``, frame ``world``): every robot, in robot id order, its
  position (float64 ``x, y, z``; a robot not in the ring yet: NaN, one that left: where it
  was last seen) and its role's colour (``red, green, blue, alpha``: the anchor red, vertex
  robots orange, the others blue, a robot gone from the ring grey);
- ``/scene`` (``foxglove.SceneUpdate``): the ring's edges and the target polygon as a faint
  ghost, every ``SCENE_EVERY`` frames, when the ring changes and at the last frame;
- ``/ring`` (JSON): the ring's order, its vertex robots, the target polygon, and each
  robot's role and what it does (as the viewer's tooltip says it), at the first frame and
  whenever one of them changes (logged before that frame's robots);
- ``/formation`` (JSON): the phase and each vertex pair's error ``|(q_{s_j+1} - q_{s_j}) -
  r*_j|``, and their largest;
- ``/estimates`` (JSON): each chain's count when a vertex robot finishes it, at that time;
- ``/log`` (``foxglove.Log``): the same counts and the mission's events, as log lines.

A flight (``polyform fly --record``) adds ``/flight/setpoints`` and ``/flight/flown``
(``foxglove.PointCloud``, 3-D) at the setpoint rate, from takeoff to landing, and a log line
where each phase begins; its frames are on the flight's clock (the robot program starts after
the takeoff).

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
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import atomic_target, check_writable_file
from ..model.ring import polygon_corners
from .channels import FLOWN_COLOUR, SETPOINT_COLOUR, Channels, _ns, vertex_errors
from .encode import POINT
from .view import _frames_of

__all__ = ["recording_frames", "write_mcap", "write_frames", "write_rosbag2", "check_recording",
           "read_points", "placed", "program_events", "first_run"]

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
    errors = _all_errors(np.asarray(pos, dtype=float), rings, targets)
    return {"t": np.asarray(result.time, dtype=float), "phase": [str(p) for p in result.phase],
            "positions": np.asarray(pos, dtype=float), "rings": rings, "targets": targets,
            "gone": gone, "errors": errors, "events": _events(result)}


def _all_errors(pos, rings, targets) -> list:
    """``vertex_errors`` of every frame, a stretch of frames with the same ring and target
    at once."""
    out, k, T = [], 0, len(rings)
    while k < T:
        j = k + 1
        while j < T and (rings[j] is rings[k] or rings[j] == rings[k]) and (
                targets[j] is targets[k] or np.array_equal(targets[j], targets[k])):
            j += 1
        v = np.asarray(rings[k][1], dtype=np.int64)
        t = np.asarray(targets[k], dtype=float)
        d = (pos[k:j][:, np.roll(v, -1)] - pos[k:j][:, v]) - (np.roll(t, -1, axis=0) - t)
        out.extend(np.hypot(d[..., 0], d[..., 1]))
        k = j
    return out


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


def program_events(result) -> list[dict]:
    """The counts and events of a run, a mission or a flight (a flight's on its own clock:
    its robot program starts after the takeoff), in time order.

    Examples
    --------
    >>> from polyformation.runtime.flight import fly
    >>> [round(e["t"], 1) for e in program_events(fly("crazyflie-7"))]
    [58.0, 64.0, 73.0]
    """
    if _is_flight(result):
        offset = _program_start(result.log)
        return [{**e, "t": e["t"] + offset} for e in _events(result.run)]
    return _events(result)


def _is_flight(result) -> bool:
    return hasattr(result, "log") and hasattr(result, "run")


def first_run(q) -> np.ndarray:
    """Positions ``(n, 2)`` of a frame, a batch's ``(..., n, 2)`` first run.

    Examples
    --------
    >>> first_run(np.zeros((3, 5, 2))).shape
    (5, 2)
    """
    q = np.asarray(q, dtype=float)
    return q.reshape(-1, q.shape[-2], 2)[0] if q.ndim > 2 else q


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
    flight = result if _is_flight(result) else None
    f = recording_frames(result if flight is None else flight.run)
    return _write(path, f, flight)


def write_frames(frames: list[dict], events: list[dict], path) -> Path:
    """Write frames kept as they went (``runtime.watch.BusWatch.frames``: each its ``t``,
    ``phase``, ``q`` and ring ``topology``) and the counts and events as an MCAP file of the
    same channels as ``write_mcap``; returns the path.

    Examples
    --------
    >>> import tempfile, os
    >>> ring = {"order": [0, 1, 2], "vertices": [0, 1, 2], "r_star": [[1, 0], [-1, 1], [0, -1]]}
    >>> q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> p = write_frames([{"t": 0.0, "phase": "formation", "q": q, "topology": ring}], [],
    ...                  os.path.join(tempfile.mkdtemp(), "w.mcap"))  # doctest: +SKIP
    """
    rings, targets, gone, errors = [], [], [], []
    for fr in frames:
        g, target = placed(fr["q"], fr["topology"])
        order, verts = fr["topology"]["order"], fr["topology"]["vertices"]
        rings.append((order, verts)), targets.append(target), gone.append(g)
        errors.append(vertex_errors(fr["q"], verts, target))
    n = max((fr["q"].shape[0] for fr in frames), default=0)
    pos = np.full((len(frames), n, 2), np.nan)
    for k, fr in enumerate(frames):
        pos[k, :fr["q"].shape[0]] = fr["q"]
    gone = [np.pad(g, (0, n - g.size)) for g in gone]
    f = {"t": np.array([fr["t"] for fr in frames], dtype=float),
         "phase": [fr["phase"] for fr in frames], "positions": pos, "rings": rings,
         "targets": targets, "gone": gone, "errors": errors,
         "events": sorted(events, key=lambda e: e["t"])}
    return _write(path, f, None)


def placed(q, ring: dict):
    """Which robots of positions ``q`` ``(n, 2)`` are gone from ``ring`` (seen, not in its
    ``order``), and the target polygon placed at its first vertex robot.

    Examples
    --------
    >>> ring = {"order": [0, 1], "vertices": [0, 1], "r_star": [[-1.0, 0.0], [1.0, 0.0]]}
    >>> gone, target = placed(np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]]), ring)
    >>> gone.tolist(), target.tolist()
    ([False, False, True], [[0.0, 0.0], [1.0, 0.0]])
    """
    q = np.asarray(q, dtype=float)
    in_ring = np.zeros(q.shape[0], dtype=bool)
    in_ring[np.asarray(ring["order"], dtype=np.int64)] = True
    gone = ~in_ring & np.isfinite(q).all(axis=1)
    target = polygon_corners(np.asarray(ring["r_star"], dtype=float),
                             q[int(ring["vertices"][0])])
    return gone, target


def _write(path, f: dict, flight) -> Path:
    """The MCAP file of the recording ``f`` (``recording_frames``), with ``flight``'s
    setpoint log if given (its program frames then on the flight's clock)."""
    foxglove = _require("foxglove", "live", "an MCAP recording")
    offset = 0.0 if flight is None else _program_start(flight.log)
    path = Path(path)
    with atomic_target(path) as tmp:
        ctx = foxglove.Context()
        # LZ4 chunks: half the CPU of zstd for files about a quarter larger (2.7 MB zstd, 3.5 MB
        # LZ4 for hexagon-120's 1,666 frames); every MCAP reader reads both
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        writer = foxglove.open_mcap(str(tmp), allow_overwrite=True, context=ctx,
                                    writer_options=MCAPWriteOptions(
                                        compression=MCAPCompression.Lz4))
        try:
            out = Channels(ctx, flight=flight is not None, keep_latest=False)
            if flight is not None:
                _log_flight(out, flight.log)
            events = [{**e, "t": e["t"] + offset} for e in f["events"]]
            clouds = out.robot_clouds(f["t"] + offset, f["positions"], f["rings"], f["gone"])
            for k, t in enumerate(f["t"] + offset):
                while events and events[0]["t"] <= t:
                    out.event(events.pop(0))
                order, verts = f["rings"][k]
                out.frame(float(t), f["phase"][k], f["positions"][k], order, verts,
                          f["targets"][k], f["gone"][k], scene=True if k == len(f["t"]) - 1
                          else None, errors=f["errors"][k], cloud=clouds[k])
            for e in events:  # (after the last frame)
                out.event(e)
        finally:
            writer.close()
    return path


def read_points(data: bytes) -> np.ndarray:
    """The positions ``(n, 2)`` of a ``/robots`` point cloud's data.

    Examples
    --------
    >>> pts = np.zeros(2, dtype=POINT); pts["x"] = [1.0, 2.0]
    >>> read_points(pts.tobytes()).tolist()
    [[1.0, 0.0], [2.0, 0.0]]
    """
    pts = np.frombuffer(data, dtype=POINT)
    return np.stack([pts["x"], pts["y"]], axis=1)


def _program_start(log: dict) -> float:
    """When a flight's robot program starts in its log's time: the setpoint before the first
    of the estimation (or, without one, the formation)."""
    from ..defaults import FLIGHT_PHASES

    phase = np.asarray(log["phase"])
    for name in ("estimation", "formation"):
        at = np.flatnonzero(phase == FLIGHT_PHASES.index(name))
        if at.size:
            return float(log["t"][at[0] - 1]) if at[0] > 0 else 0.0
    return 0.0


def _log_flight(out: Channels, log: dict) -> None:
    """A flight's log: every setpoint and the position flown (3-D), and a log line where
    each phase begins."""
    from ..defaults import FLIGHT_PHASES

    t, phase = np.asarray(log["t"], dtype=float), np.asarray(log["phase"])
    ref, flown = np.asarray(log["ref"], dtype=float), np.asarray(log["flown"], dtype=float)
    for k in np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]] if t.size else []):
        out.event({"kind": "event", "t": float(t[k]),
                   "what": f"flight: {FLIGHT_PHASES[int(phase[k])]}"})
    out.clouds(out.setpoints, t, ref, SETPOINT_COLOUR)
    out.clouds(out.flown, t, flown, FLOWN_COLOUR)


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
