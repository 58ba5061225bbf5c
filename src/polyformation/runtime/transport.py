"""Zenoh sessions for robot processes: the configuration, the keys of a swarm, free loopback
ports, and a mailbox that wakes a robot when something arrives.

By default every session is a Zenoh *peer* with multicast and gossip scouting off, listening on
one explicit ``tcp/127.0.0.1:PORT`` endpoint and connecting to explicit endpoints: nothing
leaves the machine and nothing is discovered that was not named. ``--zenoh-config FILE`` gives a
Zenoh JSON5 configuration instead (TLS, user/password, routers: Zenoh's own settings), to which
only the endpoints named on the command line are added.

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
from contextlib import closing
from pathlib import Path

from ..errors import InputError

__all__ = ["require_zenoh", "session_config", "open_session", "free_ports", "Keys", "Mailbox",
           "LOOPBACK"]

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


def session_config(listen: str | None, connect=(), config_file: str | Path | None = None):
    """A Zenoh configuration: peer mode, no scouting, the given endpoints (or the user's
    configuration file, plus the endpoints).

    Examples
    --------
    >>> conf = session_config("tcp/127.0.0.1:7447", ["tcp/127.0.0.1:7448"])
    >>> "127.0.0.1:7447" in conf.get_json("listen/endpoints")
    True
    >>> session_config("http://x")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: endpoint 'http://x' is not of the form tcp/HOST:PORT
    """
    zenoh = require_zenoh()
    connect = [_check_endpoint(c) for c in connect]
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
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps([_check_endpoint(listen)]))
    elif config_file is None:  # a session that only connects listens nowhere
        conf.insert_json5("listen/endpoints", "[]")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def open_session(listen: str | None, connect=(), config_file=None):
    """An open Zenoh session (one clear line if the endpoint cannot be opened).

    Examples
    --------
    >>> s = open_session(f"tcp/127.0.0.1:{free_ports(1)[0]}")
    >>> s.close()
    """
    zenoh = require_zenoh()
    conf = session_config(listen, connect, config_file)
    try:
        return zenoh.open(conf)
    except Exception as e:
        raise InputError(f"cannot open a Zenoh session on {listen}: {e}") from None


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

