"""ROS 2 on the wire without ROS: topics and services in rmw_zenoh's format over a Zenoh
session (``polyform swarm/fly/robot --ros2``; extra ``ros2``: rosbags for CDR and the type
hashes, xxhash for the GIDs).

What a ROS 2 node that runs ``rmw_zenoh_cpp`` (Jazzy) sees of it:

- one node, ``/<namespace>/<node>``, announced by a liveliness token
  ``@ros2_lv/<domain>/<zid>/<nid>/<id>/NN/<enclave>/<namespace>/<node>`` (a ``/`` in a name is
  written ``%``; the enclave is ``/``);
- a publisher per topic: data on ``<domain>/<topic without its leading />/<type>/<hash>``, e.g.
  ``0/polyform/robot3/pose/geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3...``, the
  payload the message in CDR (little endian, header ``00 01 00 00``), the attachment the
  publisher's sequence number (int64, from 1), the source time (int64 nanoseconds since the
  epoch) and its GID (16 bytes, a length byte before them: zenoh's own serialization), and a
  liveliness token ``.../MP/.../<topic>/<type>/<hash>/<qos>``;
- a ``std_srvs/srv/Trigger`` service per command: a queryable on its key, which decodes the
  request, calls the handler and replies with ``Trigger_Response`` (``success``,
  ``message``) and an attachment with the request's sequence number and GID; token ``SS``.

The type hashes are REP 2011's (``RIHS01_``; rosbags computes them from the Jazzy
definitions; the Trigger service's hash is that of its description with ``request_message``,
``response_message`` and ``event_message``). A GID is the XXH3-128 hash of the entity's
liveliness key expression, as rmw_zenoh makes it. QoS: reliable, volatile, keep last 10.
Tested against these formats with rosbags and zenoh-python; not tried against a real ROS 2.

Examples
--------
>>> dds_type("geometry_msgs/msg/PoseStamped")
'geometry_msgs::msg::dds_::PoseStamped_'
>>> type_hash("std_msgs/msg/String")
'RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18'
>>> type_hash(TRIGGER)
'RIHS01_eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f'
"""

from __future__ import annotations

import functools
import itertools
import json
import threading
import time

import numpy as np

from ..errors import InputError

__all__ = ["Ros2Node", "Ros2Bridge", "dds_type", "type_hash", "typestore", "attachment", "read_attachment",
           "POSE", "STRING", "TRIGGER", "QOS", "check_namespace", "ready"]

POSE, STRING, TRIGGER = "geometry_msgs/msg/PoseStamped", "std_msgs/msg/String", \
    "std_srvs/srv/Trigger"
#: The QoS in a token: reliability 1 (reliable), durability 2 (volatile), history 1 (keep
#: last), depth 10; deadline, lifespan and lease the defaults; liveliness 1 (automatic).
QOS = "1:2:1,10:,:,:1,,"


def _require():
    try:
        import rosbags  # noqa: F401
        import xxhash  # noqa: F401
    except ImportError:
        raise InputError("--ros2 needs the ros2 extra: pip install 'polyformation[ros2]'") \
            from None


def check_namespace(ns: str) -> str:
    """A ROS 2 namespace as a name: ``/`` and then ``/``-separated parts of letters, digits and
    ``_`` not starting with a digit (a leading ``/`` is added); one line on a bad one.

    Examples
    --------
    >>> check_namespace("swarm"), check_namespace("/lab/swarm_1"), check_namespace("/")
    ('/swarm', '/lab/swarm_1', '/')
    >>> check_namespace("9lives")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: --ros2: '9lives' is not a ROS 2 namespace (parts of letters, digits and _, not starting with a digit)
    """
    parts = [p for p in ns.strip("/").split("/") if p] if ns.strip("/") else []
    ok = all(p[0].isalpha() or p[0] == "_" for p in parts) and all(
        c.isalnum() or c == "_" for p in parts for c in p) and "//" not in ns.strip("/")
    if not ok:
        raise InputError(f"--ros2: {ns!r} is not a ROS 2 namespace (parts of letters, "
                         "digits and _, not starting with a digit)")
    return "/" + "/".join(parts)


def ready(namespace: str) -> str:
    """``--ros2``'s namespace checked (``check_namespace``) and the ros2 extra present: one
    line if not, before anything starts.

    Examples
    --------
    >>> ready("cf")
    '/cf'
    """
    typestore()
    return check_namespace(namespace)


def dds_type(ros_type: str) -> str:
    """The DDS name rmw_zenoh puts in keys: ``pkg/msg/Name`` as ``pkg::msg::dds_::Name_``.

    Examples
    --------
    >>> dds_type("std_srvs/srv/Trigger")
    'std_srvs::srv::dds_::Trigger_'
    """
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@functools.lru_cache(maxsize=1)
def typestore():
    """rosbags's Jazzy type store, with ``std_srvs/srv/Trigger`` (its request, response and
    event, and the service's description) added under their own names."""
    _require()
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.store import Nodetype as T

    ts = get_typestore(Stores.ROS2_JAZZY)
    name = (T.NAME,)
    ts.register({
        "std_srvs/srv/Trigger_Request": ([], [("structure_needs_at_least_one_field",
                                               (T.BASE, ("uint8", 0)))]),
        "std_srvs/srv/Trigger_Response": ([], [("success", (T.BASE, ("bool", 0))),
                                               ("message", (T.BASE, ("string", 0)))])})
    # the description hashed for the service type (not serialized): rosidl writes the
    # event's client GID, a ``char[16]`` in the .msg, as uint8[16]
    info = ts.fielddefs["service_msgs/msg/ServiceEventInfo"]
    fields = dict(ts.fielddefs)
    fields["std_srvs/srv/Trigger_Request"] = ([], [])  # (hashed as the empty structure)
    fields["service_msgs/msg/ServiceEventInfo"] = (info[0], [
        (f, (T.ARRAY, ((T.BASE, ("uint8", 0)), 16)) if f == "client_gid" else d)
        for f, d in info[1]])
    fields["std_srvs/srv/Trigger_Event"] = ([], [
        ("info", name + ("service_msgs/msg/ServiceEventInfo",)),
        ("request", (T.SEQUENCE, (name + ("std_srvs/srv/Trigger_Request",), 1))),
        ("response", (T.SEQUENCE, (name + ("std_srvs/srv/Trigger_Response",), 1)))])
    fields[TRIGGER] = ([], [
        ("request_message", name + ("std_srvs/srv/Trigger_Request",)),
        ("response_message", name + ("std_srvs/srv/Trigger_Response",)),
        ("event_message", name + ("std_srvs/srv/Trigger_Event",))])
    ts._hash_fields = fields
    return ts


@functools.lru_cache(maxsize=32)
def type_hash(ros_type: str) -> str:
    """REP 2011's ``RIHS01_`` hash of a message or service type."""
    ts = typestore()
    kept = ts.fielddefs
    try:
        ts.fielddefs = ts._hash_fields
        return ts.hash_rihs01(ros_type)
    finally:
        ts.fielddefs = kept


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: sequence number and source time (int64, little endian), then
    the GID with its length (zenoh's serialization).

    Examples
    --------
    >>> attachment(1, 2, bytes(16)).hex() == "01" + "00" * 7 + "02" + "00" * 7 + "10" + "00" * 16
    True
    """
    return seq.to_bytes(8, "little", signed=True) + stamp_ns.to_bytes(
        8, "little", signed=True) + bytes([len(gid)]) + bytes(gid)


def read_attachment(data: bytes) -> tuple[int, int, bytes]:
    """``(sequence number, source time [ns], GID)`` of an attachment.

    Examples
    --------
    >>> read_attachment(attachment(7, 8, bytes(range(16))))[:2]
    (7, 8)
    """
    data = bytes(data)
    if len(data) < 17 or len(data) != 17 + data[16]:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    return (int.from_bytes(data[:8], "little", signed=True),
            int.from_bytes(data[8:16], "little", signed=True), data[17:])


def _mangle(name: str) -> str:
    return name.replace("/", "%")


def _gid(token: str) -> bytes:
    import xxhash

    h = xxhash.xxh3_128_intdigest(token.encode())
    return (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


class _Publisher:
    def __init__(self, node: "Ros2Node", topic: str, ros_type: str) -> None:
        self.node, self.type = node, ros_type
        self.key = f"{node.domain}/{topic.strip('/')}/{dds_type(ros_type)}/{type_hash(ros_type)}"
        self.token_key = node._entity("MP", topic, ros_type)
        self.gid = _gid(self.token_key)
        self.pub = node.session.declare_publisher(self.key)
        self.token = node.session.liveliness().declare_token(self.token_key)
        self.seq = 0

    def put(self, msg) -> None:
        """Publish ``msg`` (a rosbags message of the topic's type)."""
        self.seq += 1
        self.pub.put(bytes(self.node.ts.serialize_cdr(msg, self.type)),
                     attachment=attachment(self.seq, time.time_ns(), self.gid))

    def close(self) -> None:
        self.token.undeclare()
        self.pub.undeclare()


class Ros2Node:
    """One ROS 2 node ``name`` in ``namespace`` on a Zenoh ``session`` (ROS domain
    ``domain``): ``publisher(topic, type)``, ``trigger(service, handler)``, and the messages
    it sends (``pose_message``, ``string_message``)."""

    def __init__(self, session, namespace: str = "/polyform", name: str = "polyform",
                 domain: int = 0) -> None:
        self.ts = typestore()
        self.session, self.domain = session, int(domain)
        self.ns, self.name = check_namespace(namespace), name
        self.zid = str(session.info.zid())
        self._ids = itertools.count(1)
        self.node_token = f"@ros2_lv/{self.domain}/{self.zid}/0/0/NN/%/{_mangle(self.ns)}/{name}"
        self.entities = [session.liveliness().declare_token(self.node_token)]
        self.publishers: list = []

    def topic(self, relative: str) -> str:
        """The fully qualified name of ``relative`` in the node's namespace."""
        return (self.ns.rstrip("/") + "/" + relative.strip("/")) if relative[0] != "/" \
            else relative

    def _entity(self, kind: str, topic: str, ros_type: str) -> str:
        return (f"@ros2_lv/{self.domain}/{self.zid}/0/{next(self._ids)}/{kind}/%/"
                f"{_mangle(self.ns)}/{self.name}/{_mangle(topic)}/{dds_type(ros_type)}/"
                f"{type_hash(ros_type)}/{QOS}")

    def publisher(self, relative: str, ros_type: str) -> _Publisher:
        """A publisher on ``relative`` (in the namespace) of ``ros_type``."""
        p = _Publisher(self, self.topic(relative), ros_type)
        self.publishers.append(p)
        return p

    def pose_message(self, x: float, y: float, z: float, stamp_ns: int):
        """A ``geometry_msgs/msg/PoseStamped`` in frame ``world``."""
        t = self.ts.types
        Time, Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        Pose, Point = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Point"]
        return t[POSE](header=Header(stamp=Time(sec=stamp_ns // 10**9,
                                                nanosec=stamp_ns % 10**9), frame_id="world"),
                       pose=Pose(position=Point(x=float(x), y=float(y), z=float(z)),
                                 orientation=t["geometry_msgs/msg/Quaternion"](
                                     x=0.0, y=0.0, z=0.0, w=1.0)))

    def string_message(self, text: str):
        return self.ts.types[STRING](data=text)

    def trigger(self, relative: str, handler) -> str:
        """Serve ``std_srvs/srv/Trigger`` on ``relative``: ``handler()`` returns ``(success,
        message)``; returns the service's key."""
        name = self.topic(relative)
        key = f"{self.domain}/{name.strip('/')}/{dds_type(TRIGGER)}/{type_hash(TRIGGER)}"
        token = self._entity("SS", name, TRIGGER)
        Response = self.ts.types["std_srvs/srv/Trigger_Response"]

        def answer(query) -> None:
            try:
                seq, _, client = read_attachment(query.attachment.to_bytes())
            except (AttributeError, ValueError):  # not a ROS 2 request: no answer
                return
            ok, text = handler()
            payload = bytes(self.ts.serialize_cdr(Response(success=bool(ok), message=str(text)),
                                                  "std_srvs/srv/Trigger_Response"))
            query.reply(key, payload, attachment=attachment(seq, time.time_ns(), client))
        self.entities += [self.session.declare_queryable(key, answer),
                          self.session.liveliness().declare_token(token)]
        return key

    def close(self) -> None:
        """Undeclare every publisher, service and token (the node leaves the ROS graph)."""
        for p in self.publishers:
            p.close()
        for e in self.entities:
            e.undeclare()
        self.publishers, self.entities = [], []


class Ros2Bridge:
    """A running system as ROS 2 topics and services, fed through the same hook as a live
    view (``frame``, ``setpoint``, ``event``): each robot's pose on
    ``<namespace>/robot<i>/pose`` (``geometry_msgs/msg/PoseStamped``, frame ``world``, stamped
    with the wall clock; a flight's drones where they are flown, 3-D, at most ``max_rate`` a
    second), the counts on ``<namespace>/estimates`` (``std_msgs/msg/String``, JSON), and
    the ``std_srvs/srv/Trigger`` services ``<namespace>/land`` (the run ends: a flight lands,
    a swarm stops) and, with ``wait``, ``<namespace>/start`` (a flight waits on the ground for
    it: ``wait_start``).
    ``only``: publish the pose of these robots only (a robot process: its own, without the
    services: ``services=False``)."""

    def __init__(self, session, namespace: str = "/polyform", name: str = "polyform",
                 max_rate: float = 50.0, only=None, wait: bool = False,
                 own_session: bool = False, services: bool = True) -> None:
        self.node = Ros2Node(session, namespace, name)
        self.own_session = own_session
        #: a flight watched by this bridge waits on the ground for ``start``
        self.waits_for_start = wait
        self.poses: dict = {}
        self.estimates = self.node.publisher("estimates", STRING)
        self.only = None if only is None else set(only)
        self.gap, self.sent = 1.0 / max_rate, -np.inf
        self.landing, self.started = threading.Event(), threading.Event()
        if services:  # (``start`` only where something waits for it)
            self.node.trigger("land", self._land)
            if wait:
                self.node.trigger("start", self._start)

    def _land(self):
        first = not self.landing.is_set()
        self.landing.set()
        return True, "landing" if first else "already landing"

    def _start(self):
        first = not self.started.is_set()
        self.started.set()
        return True, "started" if first else "already started"

    def stop_requested(self) -> bool:
        """Whether ``land`` was called."""
        return self.landing.is_set()

    def wait_start(self, timeout: float | None = None) -> bool:
        """Wait until ``start`` is called (or ``land``); whether it was."""
        end = None if timeout is None else time.monotonic() + timeout
        while not (self.started.is_set() or self.landing.is_set()):
            if end is not None and time.monotonic() > end:
                return False
            self.started.wait(0.1)
        return self.started.is_set()

    def _publish(self, xyz) -> None:
        ns = time.time_ns()
        for i, (x, y, z) in enumerate(np.asarray(xyz, dtype=float)):
            if (self.only is None or i in self.only) and np.isfinite([x, y, z]).all():
                if i not in self.poses:
                    self.poses[i] = self.node.publisher(f"robot{i}/pose", POSE)
                self.poses[i].put(self.node.pose_message(x, y, z, ns))

    def _due(self) -> bool:
        now = time.monotonic()
        if now - self.sent < self.gap:
            return False
        self.sent = now
        return True

    def frame(self, phase, k, dt, q, topology=None, mission=False, t=None) -> None:
        """The robots at an instant (2-D: ``z`` 0)."""
        if self._due():
            from ..viz.record import first_run

            q = first_run(q)
            self._publish(np.column_stack([q, np.zeros(len(q))]))

    def setpoint(self, t, phase, ref, flown) -> None:
        """A flight's setpoint: the drones where they are flown."""
        if self._due():
            self._publish(flown)

    def event(self, e: dict) -> None:
        """A count goes out on ``estimates`` (other events are not published)."""
        if e.get("kind") == "estimate":
            self.estimates.put(self.node.string_message(json.dumps(
                {k: e[k] for k in ("chain", "robots", "estimate")})))

    def finish(self, result=None) -> None:
        """A run's counts, once it has ended (a swarm's went out as they were reported)."""
        from ..viz.record import program_events

        for e in program_events(result) if result is not None else ():
            self.event(e)

    def close(self) -> None:
        """The node leaves the graph; a session the bridge opened itself is closed."""
        self.node.close()
        if self.own_session:
            self.node.session.close()
