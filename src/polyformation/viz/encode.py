"""The recording's costly Foxglove messages encoded here, as protobuf bytes, in bulk: the
point clouds (``foxglove.PointCloud``) and the scene's lines (``foxglove.SceneUpdate``).

A point cloud of the recording changes only in its time and its data (the frame, pose, stride
and fields are the same in every message), so its encoding is a constant part written once by
the SDK, the timestamp and the data: half the cost of building the SDK's message per frame,
and a flight's thousands of setpoints are packed with NumPy at once. The scene's ring line is
the SDK's line around points packed with NumPy, where the SDK builds a ``Point3`` per robot.
The bytes are the SDK's own where every coordinate is non-zero (the SDK leaves out a zero,
these bytes keep it) and decode to the same messages (``tests/test_record.py``).
"""

from __future__ import annotations

import numpy as np

#: A robot in a point cloud: its position (float64) and its colour.
POINT = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"),
                  ("blue", "u1"), ("alpha", "u1")])


def varint(v: int) -> bytes:
    """Protobuf's base-128 varint of ``v >= 0``.

    Examples
    --------
    >>> varint(1), varint(300)
    (b'\\x01', b'\\xac\\x02')
    """
    out = bytearray()
    while v > 0x7F:
        out.append((v & 0x7F) | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def timestamp_field(ns: int) -> bytes:
    """Field 1 of a message, a ``google.protobuf.Timestamp`` of ``ns`` nanoseconds.

    Examples
    --------
    >>> timestamp_field(1_000_000_005).hex()
    '0a0408011005'
    """
    s, n = divmod(int(ns), 10**9)
    body = (b"\x08" + varint(s) if s else b"") + (b"\x10" + varint(n) if n else b"")
    return b"\x0a" + varint(len(body)) + body


def timestamp_fields(ns) -> list:
    """``timestamp_field`` of each of the nanoseconds ``ns`` ``(T,)``, encoded at once.

    Examples
    --------
    >>> timestamp_fields([0, 1_000_000_005, 300]) == [timestamp_field(v) for v in (0, 1_000_000_005, 300)]
    True
    """
    s, n = np.divmod(np.asarray(ns, dtype=np.int64), 10**9)
    parts = []
    if np.any(s >> 35):
        raise ValueError("a timestamp beyond 2**35 s")
    for v, tag in ((s, 8), (n, 16)):  # (each part its tag and varint, or nothing when 0;
        # 5 groups of 7 bits hold every nanosecond count and 2**35 s)
        groups = (v[:, None] >> (7 * np.arange(5))) & 0x7F
        size = 1 + np.sum(v[:, None] >= 2 ** (7 * np.arange(1, 5)), axis=1)
        row = np.zeros((v.size, 6), dtype=np.uint8)
        row[:, 0] = tag
        row[:, 1:] = groups | (np.arange(5) < (size - 1)[:, None]) * 0x80
        size = np.where(v > 0, size + 1, 0)
        parts.append([r[:k].tobytes() for r, k in zip(row, size.tolist())])
    return [b"\x0a" + bytes((len(a) + len(b),)) + a + b for a, b in zip(*parts)]


class CloudEncoder:
    """Encodes a point cloud of ``POINT`` records in frame ``world``: ``encode(ns, data)``
    is the message's protobuf bytes (``m``: ``foxglove.messages``).

    Examples
    --------
    >>> from foxglove import messages as m
    >>> len(CloudEncoder(m).encode(0, bytes(32))) - len(CloudEncoder(m).const)
    36
    """

    def __init__(self, m) -> None:
        f64, u8 = m.PackedElementFieldNumericType.Float64, m.PackedElementFieldNumericType.Uint8
        self.fields = [m.PackedElementField(name=name, offset=POINT.fields[name][1],
                                            type=f64 if name in "xyz" else u8)
                       for name in POINT.names]
        self.pose = m.Pose(position=m.Vector3(), orientation=m.Quaternion(w=1.0))
        self.const = m.PointCloud(frame_id="world", point_stride=POINT.itemsize,
                                  fields=self.fields, pose=self.pose).encode()

    def encode(self, ns: int, data: bytes) -> bytes:
        """The message at ``ns`` nanoseconds with ``data`` (packed ``POINT`` records)."""
        return timestamp_field(ns) + self.const + b"\x32" + varint(len(data)) + data

    def encode_all(self, ns, raw: np.ndarray) -> list:
        """The messages at nanoseconds ``ns`` ``(T,)`` with the data ``raw[k]`` (``(T, n,
        POINT.itemsize)`` uint8)."""
        rest = self.const + b"\x32" + varint(raw[0].nbytes if len(raw) else 0)
        join = b"".join  # (one copy of each row: join reads NumPy's buffer itself)
        return [join((ts, rest, r)) for ts, r in zip(timestamp_fields(ns), raw)]


def packed(xyz, rgba) -> np.ndarray:
    """``POINT`` records as bytes ``(..., n, POINT.itemsize)``: positions ``(..., n, 2)`` or
    ``(..., n, 3)`` (z zero for 2-D) and colours ``rgba`` (uint8, ``(4,)`` for all or one per
    point).

    Examples
    --------
    >>> r = packed(np.ones((2, 3, 2)), np.array([1, 2, 3, 4], dtype=np.uint8))
    >>> r.shape, np.frombuffer(r[1].tobytes(), dtype=POINT)["y"].tolist()
    ((2, 3, 28), [1.0, 1.0, 1.0])
    """
    xyz = np.ascontiguousarray(xyz, dtype="<f8")
    k = xyz.shape[-1]
    raw = np.empty(xyz.shape[:-1] + (POINT.itemsize,), dtype=np.uint8)
    raw[..., :8 * k] = xyz.view(np.uint8).reshape(xyz.shape[:-1] + (8 * k,))
    raw[..., 8 * k:24] = 0  # (z of a 2-D cloud)
    raw[..., 24:] = rgba
    return raw


#: A scene line's point (``foxglove.Point3`` as field 5 of a ``LinePrimitive``): x and y.
_POINT3 = np.dtype([("tag", "u1"), ("len", "u1"), ("xtag", "u1"), ("x", "<f8"),
                    ("ytag", "u1"), ("y", "<f8")])


class SceneEncoder:
    """Encodes a scene of one entity ``swarm`` in frame ``world`` whose lines run through
    given points (``m``: ``foxglove.messages``; ``lines``: each line's ``LinePrimitive``
    keyword arguments, without points): ``line(i, xy)`` is line ``i`` through ``xy``, and
    ``encode(ns, lines)`` the scene of those lines at ``ns`` nanoseconds.

    Examples
    --------
    >>> from foxglove import messages as m
    >>> e = SceneEncoder(m, [{"thickness": 0.02}])
    >>> len(e.encode(0, [e.line(0, np.ones((3, 2)))])) > 3 * _POINT3.itemsize
    True
    """

    def __init__(self, m, lines: list) -> None:
        self.parts = [(m.LinePrimitive(**{k: v for k, v in kw.items() if k != "color"}).encode(),
                       m.LinePrimitive(**{k: v for k, v in kw.items() if k == "color"}).encode())
                      for kw in lines]  # (the points between the thickness and the colour,
        # as the SDK orders its fields)
        self.names = b"\x12\x05world\x1a\x05swarm"

    def line(self, i: int, xy) -> bytes:
        """Line ``i`` (its ``LinePrimitive`` bytes) through the points ``xy`` ``(k, 2)``."""
        xy = np.asarray(xy, dtype=float)
        pts = np.empty(xy.shape[0], dtype=_POINT3)
        pts["tag"], pts["len"], pts["xtag"], pts["ytag"] = 0x2A, 18, 0x09, 0x11
        pts["x"], pts["y"] = xy[:, 0], xy[:, 1]
        head, tail = self.parts[i]
        return head + pts.tobytes() + tail

    def encode(self, ns: int, lines: list) -> bytes:
        """The scene at ``ns`` nanoseconds with ``lines`` (``line``'s bytes)."""
        entity = timestamp_field(ns) + self.names + b"".join(
            b"\x5a" + varint(len(x)) + x for x in lines)
        return b"\x12" + varint(len(entity)) + entity
