"""What robot processes say to each other, typed and versioned (msgspec, MessagePack), and the
checks a robot makes before it believes a message.

Every payload is one MessagePack array: a tag naming the message type, then its fields. With a
shared key (``--key FILE``) the payload is followed by its HMAC-SHA256 under that key (32
bytes), and a robot drops what fails it. A robot drops, and counts by reason, whatever

* does not decode (``decode``), or fails the HMAC (``hmac``);
* has another schema version (``schema``), or names another swarm (``swarm``);
* comes from a robot that is not its ring neighbour on that key (``sender``);
* is for an instant far from its own (``step``: more than ``STEP_WINDOW`` away);
* holds a number that is not finite (``nonfinite``);
* repeats an instant it already has from that neighbour (``duplicate``).

None of these moves a robot or changes its memory.

Examples
--------
>>> m = Instant(swarm="s", sender=1, step=4, q=(0.0, 1.0))
>>> key = b"0123456789abcdef"
>>> decode(encode(m, key), key) == m
True
>>> decode(encode(m, None), key)
'hmac'
>>> decode(b"\\x93junk", None)
'decode'
"""

from __future__ import annotations

import hashlib
import hmac
import math
from pathlib import Path
from typing import Union

import msgspec

from ..errors import InputError

__all__ = ["SCHEMA", "STEP_WINDOW", "DROP_REASONS", "Instant", "Join", "Report", "Control",
           "Log", "encode", "decode", "check", "read_key"]

#: The version of these messages; a robot drops messages of any other.
SCHEMA = 1
#: How far (in instants) a message's instant may be from the robot's own.
STEP_WINDOW = 64
#: Why a message is dropped.
DROP_REASONS = ("decode", "hmac", "schema", "swarm", "sender", "step", "nonfinite",
                "duplicate")
_MAC = 32

Vec = tuple[float, float]


class Instant(msgspec.Struct, array_like=True, tag="s"):
    """One robot's message of one instant: what it sends each side (``robot.program.Outbox``),
    its position (what a neighbour senses), and its place in the ring: its own neighbours'
    ids and roles, its role and the ``r*`` it holds (so that, if it crashes, its neighbours find
    each other and the heir of its role knows what to take over)."""

    swarm: str
    sender: int
    step: int
    q: Vec
    schema: int = SCHEMA
    phase: int = 0
    v_succ: Vec = (0.0, 0.0)
    v_pred: Vec = (0.0, 0.0)
    ver_succ: int = 0
    ver_pred: int = 0
    pred: int = -1
    succ: int = -1
    pred_vertex: bool = False
    succ_vertex: bool = False
    vertex: bool = False
    anchor: bool = False
    up_r_star: Vec = (0.0, 0.0)
    sent: float = 0.0
    tok: int = 0
    #: a robot that joins behind the sender at this instant (``-1``: none); its successor
    #: holds the instant until that robot's join request has come
    joiner: int = -1


class Join(msgspec.Struct, array_like=True, tag="j"):
    """A new robot asks to be taken as a neighbour from instant ``step`` on: ``side`` is the
    side it will be on for the robot it asks (``succ``: behind it; ``pred``: before it)."""

    swarm: str
    sender: int
    step: int
    side: str
    q: Vec
    schema: int = SCHEMA


class Report(msgspec.Struct, array_like=True, tag="r"):
    """A robot tells the launcher something: ``kind`` is ``bound`` (the earliest instant its
    first count can end), ``final`` (its first count ended: ``value`` is the count), ``fault``
    (a neighbour vanished: ``value`` is its id, ``t`` when its token went) or ``done``."""

    swarm: str
    sender: int
    step: int
    kind: str
    value: int = 0
    t: float = 0.0
    schema: int = SCHEMA


class Control(msgspec.Struct, array_like=True, tag="c"):
    """The launcher's announcement: ``horizon`` (the paper's phase switch is at no instant
    before ``step``), ``switch`` (it is at ``step``), ``stop`` (end at ``step``), ``start``
    (instant 0's wall-clock time in ms) or ``collected`` (a ground station has robot
    ``step``'s record)."""

    swarm: str
    kind: str
    step: int
    schema: int = SCHEMA
    sender: int = -1


class Log(msgspec.Struct, array_like=True, tag="l"):
    """A robot's record of the run, handed to a ground station elsewhere at the end
    (``polyform ground``): its log rows (``runtime.node.LOG_COLUMNS``, float64 bytes), its
    events and its end summary (JSON)."""

    swarm: str
    sender: int
    rows: bytes
    events: str
    end: str
    schema: int = SCHEMA


Message = Union[Instant, Join, Report, Control, Log]
_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(Message)


def encode(msg, key: bytes | None) -> bytes:
    """The payload of ``msg`` (with its HMAC under ``key``).

    Examples
    --------
    >>> m = Control(swarm="s", kind="switch", step=65)
    >>> len(encode(m, b"k" * 16)) - len(encode(m, None))
    32
    """
    body = _encoder.encode(msg)
    if key:
        return body + hmac.new(key, body, hashlib.sha256).digest()
    return body


def decode(payload: bytes, key: bytes | None):
    """The message in ``payload``, or the reason it is dropped (``decode`` or ``hmac``).

    Examples
    --------
    >>> decode(encode(Report(swarm="s", sender=2, step=9, kind="done"), None), None).kind
    'done'
    """
    if key:
        if len(payload) <= _MAC:
            return "hmac"
        body, mac = payload[:-_MAC], payload[-_MAC:]
        if not hmac.compare_digest(mac, hmac.new(key, body, hashlib.sha256).digest()):
            return "hmac"
        payload = body
    try:
        return _decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
        return "decode"


def _finite(msg) -> bool:
    if isinstance(msg, Instant):
        return math.isfinite(msg.q[0] + msg.q[1] + msg.v_succ[0] + msg.v_succ[1] + msg.v_pred[0]
                             + msg.v_pred[1] + msg.up_r_star[0] + msg.up_r_star[1] + msg.sent) \
            or all(map(math.isfinite, (*msg.q, *msg.v_succ, *msg.v_pred, *msg.up_r_star,
                                       msg.sent)))
    for name in msg.__struct_fields__:
        v = getattr(msg, name)
        if isinstance(v, float) and not math.isfinite(v):
            return False
        if isinstance(v, tuple) and not all(math.isfinite(x) for x in v):
            return False
    return True


def check(msg, swarm: str, senders, step: int | None = None) -> str | None:
    """Why a decoded message is dropped (``None``: it is kept). ``senders``: the ids this
    message may come from; ``step``: the receiver's instant (``None``: any).

    Examples
    --------
    >>> m = Instant(swarm="s", sender=3, step=100, q=(0.0, 0.0))
    >>> check(m, "s", {3}, 99), check(m, "s", {4}, 99), check(m, "s", {3}, 0)
    (None, 'sender', 'step')
    """
    if msg.schema != SCHEMA:
        return "schema"
    if msg.swarm != swarm:
        return "swarm"
    if senders is not None and msg.sender not in senders:
        return "sender"
    if not _finite(msg):
        return "nonfinite"
    if step is not None and abs(msg.step - step) > STEP_WINDOW:
        return "step"
    return None


def read_key(path) -> bytes:
    """The shared key in ``path`` (its bytes, surrounding white space stripped; at least 16).

    Examples
    --------
    >>> import tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "key")
    >>> _ = open(path, "w").write("0123456789abcdef  ")
    >>> read_key(path)
    b'0123456789abcdef'
    """
    try:
        key = Path(path).read_bytes().strip()
    except OSError as e:
        raise InputError(f"--key {path}: {e.strerror or e}") from None
    if len(key) < 16:
        raise InputError(f"--key {path}: the key must be at least 16 bytes, got {len(key)}")
    return key


def __getattr__(name: str):
    """``State``, the former name of ``Instant`` (a robot's message of an instant; the robot
    program's memory is ``robot.program.State``), with a notice."""
    if name == "State":
        from ..model.registry import notice

        notice("runtime.wire.State is now runtime.wire.Instant")
        return Instant
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
