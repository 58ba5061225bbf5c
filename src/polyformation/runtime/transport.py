"""What robot processes and the launcher need of a middleware (``Transport``), its Zenoh
implementation (``ZenohTransport``: the configuration, sessions), the keys of a swarm, free
loopback ports, and a mailbox that wakes a robot when something arrives. ``runtime.loopback``
is the other implementation: robots in threads of one process, for tests.

By default every session is a Zenoh *peer* with multicast and gossip scouting off, listening on
one explicit ``tcp/127.0.0.1:PORT`` endpoint and connecting to explicit endpoints: nothing
leaves the machine and nothing is discovered that was not named. ``--zenoh-config FILE`` gives a
Zenoh JSON5 configuration instead (TLS, user/password, routers: Zenoh's own settings), to which
only the endpoints named on the command line are added. A session that listens nowhere and
connects is a Zenoh *client* of what it connects to: a router (``open_router``, ``polyform
router``), through which the swarm's robots and its ground station then exchange everything.

Keys of swarm ``S`` (one robot ``I`` publishes on its own key only):

``polyform/S/robot/I``    the robot's messages (``runtime.wire``), one per instant
``polyform/S/alive/I``    its liveliness token
``polyform/S/join/I``     where a joiner asks robot ``I`` to take it as a neighbour
``polyform/S/report``     robots' reports to the launcher (rounds ended, faults seen, the end)
``polyform/S/control``    the launcher's announcements (the phase switch, the end)
"""

from __future__ import annotations

import json
import socket
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass
from contextlib import closing
from pathlib import Path
from typing import Callable, Iterable

from ..errors import InputError
from ..model.registry import Registry, Variant

__all__ = ["require_zenoh", "session_config", "open_session", "open_router", "require_secured",
           "free_ports", "Keys", "Mailbox", "LOOPBACK", "Transport", "ZenohTransport", "TRANSPORTS", "TransportKind"]

LOOPBACK = "127.0.0.1"


def require_zenoh():
    """The ``zenoh`` module, or one clear line on how to get it.

    Examples
    --------
    >>> require_zenoh().__name__
    'zenoh'
    """
    try:
        import zenoh  # noqa: F401
        import msgspec  # noqa: F401
    except ImportError:
        raise InputError("robot processes need the zenoh extra: pip install "
                         "'polyformation[zenoh]' (eclipse-zenoh and msgspec)") from None
    return zenoh


def _check_endpoint(e: str) -> str:
    proto, _, rest = e.partition("/")
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream") or not rest:
        raise InputError(f"endpoint {e!r} is not of the form tcp/HOST:PORT")
    if proto in ("tcp", "udp", "tls", "quic", "ws") and not (host and port.isdigit()):
        raise InputError(f"endpoint {e!r} is not of the form tcp/HOST:PORT")
    return e


MODES = ("peer", "client", "router")


def session_config(listen: str | None, connect=(), config_file: str | Path | None = None,
                   mode: str = "peer", lease_s: float | None = None):
    """A Zenoh configuration: ``mode`` (``peer``; a ``client`` reaches the others only
    through the router it connects to; a ``router`` routes for its clients), no scouting,
    the given endpoints (or the user's configuration file, plus the endpoints). ``lease_s``:
    the lease this session declares: a session silent that long (a frozen process) is taken
    as gone by the others, its links closed and its liveliness tokens undeclared (Zenoh's
    default: 10 s); it sends a keep-alive every quarter of it.

    Examples
    --------
    >>> conf = session_config("tcp/127.0.0.1:7447", ["tcp/127.0.0.1:7448"])
    >>> "127.0.0.1:7447" in conf.get_json("listen/endpoints")
    True
    >>> session_config(None, ["tcp/127.0.0.1:7447"], mode="client").get_json("mode")
    '"client"'

    >>> session_config("http://x")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: endpoint 'http://x' is not of the form tcp/HOST:PORT
    """
    zenoh = require_zenoh()
    connect = [_check_endpoint(c) for c in connect]
    if mode not in MODES:
        raise InputError(f"a Zenoh session is a peer, client or router, not {mode!r}")
    if config_file is not None:
        if not Path(config_file).is_file():
            raise InputError(f"--zenoh-config {config_file}: no such file")
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except Exception as e:  # zenoh raises its own error type for a bad file
            why = str(e).split(" at /")[0]  # without the Rust source location
            why = " ".join(why.replace("\\n", " ").split())
            raise InputError(f"--zenoh-config {config_file}: {why}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps([_check_endpoint(listen)]))
    elif config_file is None:  # a session that only connects listens nowhere
        conf.insert_json5("listen/endpoints", "[]")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if lease_s is not None:
        conf.insert_json5("transport/link/tx/lease", str(max(1, round(1e3 * lease_s))))
        conf.insert_json5("transport/link/tx/keep_alive", "4")
    return conf


def open_session(listen: str | None, connect=(), config_file=None, mode: str = "peer",
                 lease_s: float | None = None):
    """An open Zenoh session (``session_config``; one clear line if it cannot be opened).

    Examples
    --------
    >>> s = open_session(f"tcp/127.0.0.1:{free_ports(1)[0]}")
    >>> s.close()
    """
    zenoh = require_zenoh()
    conf = session_config(listen, connect, config_file, mode, lease_s)
    try:
        return zenoh.open(conf)
    except Exception as e:
        where = listen if listen is not None else ", ".join(connect) or "no endpoint"
        why = " ".join(str(e).split(" at /")[0].split())
        raise InputError(f"cannot open a Zenoh {mode} session on {where}: {why}") from None


def require_secured(endpoints, key, config_file) -> None:
    """Refuse an endpoint off loopback unless every message is signed (``--key``) or the
    Zenoh configuration file says how the link is secured (``--zenoh-config``: TLS,
    authentication): one line naming the endpoint.

    Examples
    --------
    >>> require_secured(["tcp/127.0.0.1:7447", None, "tcp/localhost:7448"], None, None)
    >>> require_secured(["tcp/10.0.0.2:7447"], None, None)
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: tcp/10.0.0.2:7447 is off loopback: give --key FILE (HMAC on every message) or --zenoh-config FILE (TLS)
    """
    import ipaddress

    if key is not None or config_file is not None:
        return
    for e in endpoints:
        if not e:
            continue
        host = _check_endpoint(e).split("/", 1)[1].rpartition(":")[0].strip("[]")
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            raise InputError(f"{e} is off loopback: give --key FILE (HMAC on every message) "
                             "or --zenoh-config FILE (TLS)")


def open_router(listen, connect=(), config_file=None) -> object:
    """A Zenoh router session listening on the endpoints ``listen`` and linked to the routers
    at ``connect`` (no scouting): robots, ground stations and other routers that connect to
    it exchange through it (``polyform router``; ``polyform swarm --router`` and
    ``--hosts``). ``config_file``: a Zenoh configuration to start from (TLS: the router's
    certificate and key, and the authority it trusts for the routers it links to).

    Examples
    --------
    >>> r = open_router([f"tcp/127.0.0.1:{free_ports(1)[0]}"])
    >>> r.close()
    """
    zenoh = require_zenoh()
    listen = [_check_endpoint(e) for e in listen]
    if not listen:
        raise InputError("a router listens somewhere: give --listen tcp/HOST:PORT")
    if config_file is not None:
        conf = session_config(None, (), config_file)
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints",
                          json.dumps([_check_endpoint(e) for e in connect]))
    try:
        return zenoh.open(conf)
    except Exception as e:
        why = " ".join(str(e).split(" at /")[0].split())
        raise InputError(f"cannot start a Zenoh router on {', '.join(listen)}: {why}") from None


def free_ports(count: int) -> list[int]:
    """``count`` TCP ports free on the loopback interface now.

    Examples
    --------
    >>> a, b = free_ports(2)
    >>> a != b and 0 < a < 65536
    True
    """
    socks, ports = [], []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((LOOPBACK, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            with closing(s):
                pass
    return ports


class Keys:
    """The key expressions of one swarm."""

    def __init__(self, swarm: str) -> None:
        if not swarm or any(c in swarm for c in "/*$#?"):
            raise InputError(f"swarm name {swarm!r} must be non-empty, without / * $ # ?")
        self.swarm = swarm
        self.base = f"polyform/{swarm}"

    def robot(self, i) -> str:
        return f"{self.base}/robot/{i}"

    def alive(self, i) -> str:
        return f"{self.base}/alive/{i}"

    def join(self, i) -> str:
        return f"{self.base}/join/{i}"

    def log(self, i) -> str:
        return f"{self.base}/log/{i}"

    @property
    def report(self) -> str:
        return f"{self.base}/report"

    @property
    def control(self) -> str:
        return f"{self.base}/control"


class Mailbox:
    """Payloads that Zenoh's threads hand over, in arrival order, and a wait that wakes when
    one arrives. ``put`` is the callback given to a subscriber."""

    def __init__(self) -> None:
        self._items: list = []
        self._cond = threading.Condition()

    def put(self, item) -> None:
        with self._cond:
            self._items.append(item)
            self._cond.notify()

    def take(self, timeout: float | None = None) -> list:
        """Everything that arrived; waits up to ``timeout`` seconds if nothing has."""
        with self._cond:
            if not self._items and timeout:
                self._cond.wait(timeout)
            items, self._items = self._items, []
        return items



class Transport(ABC):
    """The middleware as a robot process and the launcher use it: keys carry byte payloads;
    a key may be served (answered on query from a history); a liveliness token says that a
    participant is up. Every handle a method returns has ``undeclare()``.

    Implementations: ``ZenohTransport`` (one Zenoh session) and ``runtime.loopback``'s
    ``LoopbackTransport`` (threads of one process, no network).
    """

    @abstractmethod
    def publisher(self, key: str, *, lossy: bool = False) -> Callable[[bytes], None]:
        """A function that puts payloads on ``key`` (``lossy``: dropped when the way is
        congested, rather than blocking the sender)."""

    @abstractmethod
    def put(self, key: str, payload: bytes, *, local: bool = False) -> None:
        """One payload on ``key`` (``local``: for this transport's own subscribers only)."""

    @abstractmethod
    def subscribe(self, key: str, callback: Callable[[bytes], None]):
        """Call ``callback(payload)`` for every payload put on ``key``, on another thread."""

    @abstractmethod
    def channel(self, key: str):
        """A queue of ``key``'s payloads that the caller reads itself: ``try_recv()`` (a
        payload or None) and ``recv()`` (waits for one)."""

    @abstractmethod
    def serve(self, key: str, answer: Callable[[], Iterable[bytes]]):
        """Answer queries on ``key`` with the payloads ``answer()`` gives."""

    @abstractmethod
    def query(self, key: str, timeout: float) -> list:
        """The payloads whoever serves ``key`` answers, within ``timeout`` seconds."""

    @abstractmethod
    def token(self, key: str):
        """Declare this participant alive under ``key`` until the handle is undeclared or the
        transport closed."""

    @abstractmethod
    def watch_alive(self, key: str, callback: Callable[[bool], None]):
        """Call ``callback(True)`` when a token on ``key`` appears (also one there already),
        ``callback(False)`` when it vanishes."""

    @abstractmethod
    def alive(self, pattern: str, timeout: float) -> list:
        """The keys of the tokens alive now that match ``pattern`` (``*`` for one chunk)."""

    @abstractmethod
    def close(self) -> None:
        """Close everything; a closed transport's tokens vanish."""

    def connected(self) -> bool:
        """Whether this transport reaches the others now (a client: whether it holds a link
        to a router)."""
        return True


class ZenohTransport(Transport):
    """``Transport`` over one Zenoh session (``open_session``'s configuration).

    Examples
    --------
    >>> t = ZenohTransport(f"tcp/127.0.0.1:{free_ports(1)[0]}")
    >>> ch = t.channel("demo/a")
    >>> t.put("demo/a", b"hello", local=True)
    >>> ch.recv()
    b'hello'
    >>> t.close()
    """

    def __init__(self, listen: str | None, connect=(), config_file=None,
                 mode: str | None = None, lease_s: float | None = None) -> None:
        self.zenoh = z = require_zenoh()
        if mode is None and config_file is not None:  # the file's own
            mode = json.loads(session_config(None, (), config_file).get_json("mode"))
        if mode is None:  # listening nowhere and connecting: a client of that router (or peer)
            mode = "client" if listen is None and connect else "peer"
        self.mode = mode
        self.session = open_session(listen, connect, config_file, mode, lease_s)
        self._block, self._reliable = z.CongestionControl.BLOCK, z.Reliability.RELIABLE

    def publisher(self, key, *, lossy=False):
        z = self.zenoh
        pub = self.session.declare_publisher(
            key, express=lossy, reliability=self._reliable,
            congestion_control=z.CongestionControl.DROP if lossy else self._block)
        return pub.put

    def put(self, key, payload, *, local=False):
        if local:
            self.session.put(key, payload, allowed_destination=self.zenoh.Locality.SESSION_LOCAL)
        else:
            self.session.put(key, payload, congestion_control=self._block)

    def subscribe(self, key, callback):
        return self.session.declare_subscriber(key, lambda s: callback(s.payload.to_bytes()))

    def channel(self, key):
        return _ZenohChannel(self.session.declare_subscriber(
            key, self.zenoh.handlers.FifoChannel(4096)))

    def serve(self, key, answer):
        def reply(query):
            for payload in answer():
                query.reply(key, payload)
        return self.session.declare_queryable(key, reply)

    def query(self, key, timeout):
        replies = self.session.get(key, timeout=timeout,
                                   consolidation=self.zenoh.ConsolidationMode.NONE)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    def token(self, key):
        return self.session.liveliness().declare_token(key)

    def watch_alive(self, key, callback):
        delete = self.zenoh.SampleKind.DELETE
        return self.session.liveliness().declare_subscriber(
            key, lambda s: callback(s.kind != delete), history=True)

    def alive(self, pattern, timeout):
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(pattern,
                                                                          timeout=timeout)
                if r.ok is not None]

    def close(self):
        self.session.close()

    def connected(self):
        return self.mode != "client" or any(True for _ in self.session.info.routers_zid())


class _ZenohChannel:
    """A Zenoh FIFO subscriber read as payloads."""

    def __init__(self, sub) -> None:
        self.sub = sub

    def try_recv(self):
        sample = self.sub.try_recv()
        return None if sample is None else sample.payload.to_bytes()

    def recv(self):
        return self.sub.recv().payload.to_bytes()

    def undeclare(self):
        self.sub.undeclare()


@dataclass(frozen=True)
class TransportKind(Variant):
    """A transport a swarm can run over; ``processes``: whether every robot is an OS process
    of its own (else a thread of the launcher's process).

    Examples
    --------
    >>> [(t.name, t.processes) for t in TRANSPORTS]
    [('zenoh', True), ('loopback', False)]
    >>> TRANSPORTS.get("loopback").executor
    'robot-threads'
    """

    processes: bool = True

    @property
    def executor(self) -> str:
        """What a summary names as the backend of a swarm over it: ``robot-processes`` or
        ``robot-threads``."""
        return "robot-processes" if self.processes else "robot-threads"


#: The transports ``polyform swarm --transport`` runs over.
TRANSPORTS: Registry[TransportKind] = Registry("transport")
TRANSPORTS.register(TransportKind("zenoh", "one OS process per robot over Zenoh (peer mode on "
                                           "loopback TCP, or --zenoh-config)"))
TRANSPORTS.register(TransportKind("loopback", "every robot a thread of this process, no network "
                                              "(tests and debugging; lockstep)",
                                  processes=False))
