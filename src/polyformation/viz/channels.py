"""The recording's channels on a foxglove ``Context`` (``Channels``): what ``viz.record``
writes to an MCAP file and ``viz.live`` serves, frame by frame, with the messages each channel
carries (the module doc of ``viz.record`` lists them).
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np

from .encode import CloudEncoder, SceneEncoder, packed
from .view import ring_roles

__all__ = ["Channels", "vertex_errors"]

#: Role colours (RGBA): as the viewer draws them.
COLOURS = {"anchor": (0.84, 0.15, 0.16, 1.0), "vertex": (1.0, 0.5, 0.05, 1.0),
           "robot": (0.12, 0.47, 0.71, 1.0), "gone": (0.6, 0.6, 0.6, 1.0)}
#: A flight's setpoints (light blue) and the positions flown (dark blue).
SETPOINT_COLOUR, FLOWN_COLOUR = (0.55, 0.75, 1.0, 0.6), (0.1, 0.1, 0.4, 1.0)


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _ns_all(t) -> np.ndarray:
    """``_ns`` of each of the times ``t`` (NumPy rounds halves to even, as Python does)."""
    return np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def _stamp(m, ns: int):
    """A foxglove ``Timestamp`` of ``ns`` nanoseconds (``m``: ``foxglove.messages``)."""
    return m.Timestamp(ns // 10**9, ns % 10**9)


def vertex_errors(q, vertices, target) -> np.ndarray:
    """Each vertex pair's error ``|(q_{s_j+1} - q_{s_j}) - (t_{j+1} - t_j)|`` for positions
    ``q``, vertex robots ``vertices`` and the target polygon ``target`` (their places).

    Examples
    --------
    >>> vertex_errors(np.array([[0.0, 0.0], [1.0, 0.0]]), [0, 1], [[0.0, 0.0], [2.0, 0.0]])
    array([1., 1.])
    """
    q, t = np.asarray(q, dtype=float), np.asarray(target, dtype=float)
    v = np.asarray(vertices, dtype=np.int64)
    nxt = np.concatenate((v[1:], v[:1]))  # (np.roll's values, without its overhead)
    d = (q[nxt] - q[v]) - (np.concatenate((t[1:], t[:1])) - t)
    return np.hypot(d[:, 0], d[:, 1])


_FORMATION_SCHEMA = {"type": "object", "properties": {
    "phase": {"type": "string"}, "vertex_errors": {"type": "array", "items": {"type": "number"}},
    "max_vertex_error": {"type": "number"},
    "target": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}}}
_ESTIMATE_SCHEMA = {"type": "object", "properties": {
    "chain": {"type": "array", "items": {"type": "integer"}}, "robots": {"type": "integer"},
    "estimate": {"type": "integer"}}}

_RING_SCHEMA = {"type": "object", "properties": {
    "order": {"type": "array", "items": {"type": "integer"}},
    "vertices": {"type": "array", "items": {"type": "integer"}},
    "target": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
    "roles": {"type": "array", "items": {"type": "string"}},
    "info": {"type": "array", "items": {"type": "string"}}}}


#: The scene (ring edges, target ghost) is sent every ``SCENE_EVERY`` frames, whenever the
#: ring changes, and at the last frame: its lines are the costly part of a frame, and they are
#: a guide (the robots themselves are in every frame).
SCENE_EVERY = 20


class Channels:
    """The recording's channels on a foxglove ``Context`` (an MCAP file, a live server, or
    both): ``frame`` logs a frame's robots, scene and errors, ``event`` a count or an event.
    ``latest`` keeps the last message of each channel (for a client that connects late; not
    kept where ``keep_latest`` is false: a file)."""

    def __init__(self, ctx, flight: bool = False, keep_latest: bool = True) -> None:
        import foxglove
        from foxglove import channels as ch
        from foxglove import messages as m

        self.m = m
        self.cloud = CloudEncoder(m)  # (point clouds: encoded here, on raw channels)
        cloud = functools.partial(foxglove.Channel, context=ctx, message_encoding="protobuf",
                                  schema=m.PointCloud.get_schema())
        self.robots = cloud("/robots")
        self.scene = foxglove.Channel("/scene", context=ctx, message_encoding="protobuf",
                                      schema=m.SceneUpdate.get_schema())
        loop = m.LinePrimitiveLineType.LineLoop  # (the ring's edges, the target's ghost)
        self.lines = SceneEncoder(m, [
            {"type": loop, "thickness": 0.02, "color": m.Color(r=0.5, g=0.5, b=0.5, a=0.8)},
            {"type": loop, "thickness": 0.03, "color": m.Color(r=0.2, g=0.6, b=0.2, a=0.35)}])
        self._ghost, self._order = (None, b""), (None, None)
        self.log = ch.LogChannel("/log", context=ctx)
        self.formation = foxglove.Channel("/formation", context=ctx, schema=_FORMATION_SCHEMA)
        self.estimates = foxglove.Channel("/estimates", context=ctx, schema=_ESTIMATE_SCHEMA)
        self.ring = foxglove.Channel("/ring", context=ctx, schema=_RING_SCHEMA)
        if flight:  # a flight's setpoints and the positions flown, at the setpoint rate
            self.setpoints = cloud("/flight/setpoints")
            self.flown = cloud("/flight/flown")
        self.latest: dict = {}
        self.keep_latest = keep_latest
        self._roles: dict = {}
        self._since_scene, self._scene_ring = SCENE_EVERY, None
        self._ring_key, self._given, self._ring_now = (None,) * 3, (None,) * 4, None
        self._ring_text = ('', '')
        self._rgba: dict = {}

    def _log(self, channel, msg, ns: int) -> None:
        channel.log(msg, log_time=ns)
        if self.keep_latest:
            self.latest[channel.topic()] = (channel, msg, ns)

    def _colours(self, ring, gone, n: int) -> np.ndarray:
        gone = np.asarray(gone, dtype=bool)
        key = (ring, n, gone.tobytes())
        if key not in self._roles:  # (the ring and who is gone seldom change)
            roles, _ = ring_roles(ring[0], ring[1], n)
            rgba = np.array([COLOURS.get(r, COLOURS["gone"]) for r in roles])
            rgba[gone] = COLOURS["gone"]
            self._roles[key] = np.round(rgba * 255).astype(np.uint8)
        return self._roles[key]

    def frame(self, t: float, phase: str, q, order, vertices, target, gone,
              scene: bool | None = None, errors=None, cloud: bytes | None = None) -> None:
        """Frame at time ``t`` [s]: positions ``q`` ``(n, 2)``, the ring (``order``,
        ``vertices``), the target polygon, the robots ``gone`` from the ring. ``scene``: send
        the scene's lines (``None``: every ``SCENE_EVERY`` frames and when the ring changes).
        ``cloud``: the frame's ``/robots`` message, if encoded already (``robot_clouds``)."""
        q = np.asarray(q, dtype=float)
        n = q.shape[0]
        g, moved = self._given, None
        if order is not g[0] or vertices is not g[1] or target is not g[2] or n != g[3]:
            moved = self._ring_message(t, order, vertices, target, n)
        ring = self._ring_now
        if cloud is None:
            self._cloud(self.robots, t, q, self._colours(ring, gone, n))
        else:
            self._log(self.robots, cloud, _ns(t))
        self._since_scene += 1
        if scene is None:
            scene = self._since_scene >= SCENE_EVERY or ring != self._scene_ring
        if scene:
            self.scene_now(t, q, order, target)
            self._scene_ring = ring
        err = vertex_errors(q, vertices, target) if errors is None else errors
        self._log(self.formation, _formation_json(phase, err, moved), _ns(t))

    def _ring_message(self, t: float, order, vertices, target, n: int):
        """``/ring`` where the ring changed (with the target placed then); where only the
        target moved (a live view's moves with its first vertex robot), the target, for this
        frame's ``/formation``. A caller hands over the same objects while they hold."""
        g = self._given
        self._given = (order, vertices, target, n)
        if order is not g[0] or vertices is not g[1] or n != g[3]:
            ring = (tuple(int(r) for r in order), tuple(int(v) for v in vertices))
            if (ring, n) != self._ring_key[:2]:
                roles, info = ring_roles(ring[0], ring[1], n)
                self._ring_text = ('{"order":%s,"vertices":%s,"target":' % (
                    json.dumps(ring[0]), json.dumps(ring[1])), ',"roles":%s,"info":%s}' % (
                    json.dumps(roles), json.dumps(info)))
            self._ring_now = ring
        target = np.asarray(target, dtype=float)
        key = (self._ring_now, n, np.round(target, 9).tobytes())
        if key == self._ring_key:
            return None
        moved = key[:2] == self._ring_key[:2]
        self._ring_key = key
        if moved:
            return target
        head, tail = self._ring_text  # (before the robots: a frame's ring is known with it)
        self._log(self.ring, (head + json.dumps(target.tolist()) + tail).encode(), _ns(t))
        return None

    def points(self, channel, t: float, xyz, rgba) -> None:
        """Positions ``xyz`` ``(n, 3)`` in one colour ``rgba`` (0..1) on a point-cloud
        channel at ``t`` [s]."""
        key = tuple(rgba)
        if key not in self._rgba:
            self._rgba[key] = np.round(np.asarray(rgba) * 255).astype(np.uint8)
        self._cloud(channel, t, xyz, self._rgba[key])

    def _cloud(self, channel, t: float, xyz, rgba) -> None:
        """A point cloud at ``t`` [s]: positions ``(n, 2)`` or ``(n, 3)``, colours ``rgba``
        (uint8, one per point or one for all), packed as ``POINT``."""
        ns = _ns(t)
        self._log(channel, self.cloud.encode(ns, packed(xyz, rgba).tobytes()), ns)

    def robot_clouds(self, t, q, rings, gone) -> list:
        """The ``/robots`` messages of frames at times ``t`` ``(T,)`` [s], encoded at once:
        positions ``q`` ``(T, n, 2)``, each frame's ring ``(order, vertices)`` and robots
        gone (a ring repeated as the same objects is read once)."""
        q = np.asarray(q, dtype=float)
        rgba = np.empty(q.shape[:2] + (4,), dtype=np.uint8)
        rings_seen: dict = {}  # (by identity, each held here: an id is not reused meanwhile)
        colours: dict = {}
        for k, ((order, verts), g) in enumerate(zip(rings, gone)):
            held = rings_seen.get((id(order), id(verts)))
            if held is None:
                held = rings_seen[(id(order), id(verts))] = (order, verts, (
                    tuple(int(r) for r in order), tuple(int(v) for v in verts)))
            key = (id(held), np.asarray(g, dtype=bool).tobytes())
            if key not in colours:
                colours[key] = self._colours(held[2], g, q.shape[1])
            rgba[k] = colours[key]
        ns = _ns_all(t)
        return self.cloud.encode_all(ns, packed(q, rgba))

    def clouds(self, channel, t, xyz, rgba) -> None:
        """Point clouds at times ``t`` ``(T,)`` [s], positions ``(T, n, 3)``, in one colour
        ``rgba`` (0..1): packed at once (a flight's setpoints)."""
        raw = packed(xyz, np.round(np.asarray(rgba) * 255).astype(np.uint8))
        ns = _ns_all(t)
        log = channel.log
        for k, msg in zip(ns.tolist(), self.cloud.encode_all(ns, raw)):
            log(msg, log_time=k)
        if raw.shape[0] and self.keep_latest:
            self.latest[channel.topic()] = (channel, msg, k)

    def scene_now(self, t: float, q, order, target) -> None:
        """The scene's lines for positions ``q`` at ``t`` [s], now."""
        ns = _ns(t)
        self._since_scene, self._scene_ring = 0, None
        q = np.asarray(q, dtype=float)
        if order is not self._order[0]:  # (a caller hands over the same order while it holds)
            self._order = (order, np.asarray(order, dtype=np.int64))
        ring = q[self._order[1]]
        key = np.asarray(target, dtype=float).tobytes()
        if key != self._ghost[0]:
            self._ghost = (key, self.lines.line(1, np.asarray(target, dtype=float)))
        self._log(self.scene, self.lines.encode(ns, [
            self.lines.line(0, ring[np.isfinite(ring).all(axis=1)]), self._ghost[1]]), ns)

    def event(self, e: dict) -> None:
        """A count (``kind`` ``estimate``: ``chain``, ``robots``, ``estimate``) or an event
        (``what``), at ``e["t"]`` [s]."""
        m = self.m
        ns = _ns(e["t"])
        if e["kind"] == "estimate":
            self._log(self.estimates, {k: e[k] for k in ("chain", "robots", "estimate")}, ns)
            text = f"chain {e['chain'][0]} -> {e['chain'][1]} counted: {e['estimate']} robots"
            if e["estimate"] != e["robots"]:
                text += f" (it has {e['robots']})"
        else:
            text = e["what"]
        self._log(self.log, m.Log(timestamp=_stamp(m, ns), level=m.LogLevel.Info, message=text,
                                  name="polyformation"), ns)


def _finite(xs) -> list:
    return [float(x) if math.isfinite(x) else None for x in xs]


def _num(x: float) -> str:
    return repr(x) if math.isfinite(x) else "null"


def _formation_json(phase: str, err, target=None) -> bytes:
    """The ``/formation`` message, encoded here (a few times faster than the SDK's dict):
    the phase, each vertex pair's error and the largest (17 significant digits: the same
    float read back; non-finite: null), and the ``target`` polygon where it moved."""
    errs = err.tolist() if isinstance(err, np.ndarray) else [float(x) for x in err]
    if errs and math.isfinite(sum(errs)):  # (all finite: the common case, the quick way)
        body = _formats(len(errs)) % (*errs, max(errs))
    else:
        body = "%s],\"max_vertex_error\":%s" % (",".join(map(_num, errs)), _num(
            float(np.max(err)) if errs else math.nan))
    if target is not None:
        body += ',"target":%s' % json.dumps(np.asarray(target, dtype=float).tolist())
    return ('{"phase":%s,"vertex_errors":[%s}' % (_quoted(phase), body)).encode()


@functools.lru_cache(maxsize=16)
def _quoted(phase: str) -> str:
    return json.dumps(phase)


@functools.lru_cache(maxsize=64)
def _formats(m: int) -> str:
    """The format of ``m`` vertex errors and the largest, in ``/formation``."""
    return ",".join(["%.17g"] * m) + "],\"max_vertex_error\":%.17g"
