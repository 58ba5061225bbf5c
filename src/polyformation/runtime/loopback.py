"""The in-process transport: every participant a ``LoopbackTransport`` of one ``LoopbackHub``,
robots in threads of one process, no sockets and no middleware.

It keeps what the robot processes rely on in Zenoh: a payload put on a key reaches every
subscriber of that key in the order it was put; a served key answers queries; a token vanishes
when its transport closes, and whoever watches it hears so. Delivery is synchronous (the
subscriber's callback runs on the putting thread; a channel is a queue), so callbacks must be
short, as Zenoh's are.
"""

from __future__ import annotations

import queue
import threading

from .transport import Transport

__all__ = ["LoopbackHub", "LoopbackTransport"]


def _matches(pattern: str, key: str) -> bool:
    """Whether ``key`` matches ``pattern``, where a ``*`` chunk matches any one chunk."""
    a, b = pattern.split("/"), key.split("/")
    return len(a) == len(b) and all(x == "*" or x == y for x, y in zip(a, b))


class _Handle:
    def __init__(self, close) -> None:
        self._close = close

    def undeclare(self) -> None:
        close, self._close = self._close, None
        if close is not None:
            close()


class _Channel(_Handle):
    def __init__(self, close) -> None:
        super().__init__(close)
        self.q: queue.SimpleQueue = queue.SimpleQueue()

    def try_recv(self):
        try:
            return self.q.get_nowait()
        except queue.Empty:
            return None

    def recv(self):
        return self.q.get()


class LoopbackHub:
    """The keys, servers and tokens that the transports of one process share.

    Examples
    --------
    >>> hub = LoopbackHub()
    >>> a, b = hub.transport(), hub.transport()
    >>> got = []
    >>> _ = b.subscribe("s/x", got.append)
    >>> a.publisher("s/x")(b"one")
    >>> _ = a.token("s/alive/a")
    >>> b.alive("s/alive/*", 0.1), got
    (['s/alive/a'], [b'one'])
    >>> _ = b.watch_alive("s/alive/a", lambda up: got.append(up))
    >>> a.close()
    >>> got
    [b'one', True, False]
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subs: dict[str, list] = {}      # key -> [(owner, deliver)]
        self.servers: dict[str, list] = {}   # key -> [answer]
        self.tokens: dict[str, int] = {}     # key -> how many declared it
        self.watchers: dict[str, list] = {}  # key -> [callback]
        self.wild = False  # whether some subscription holds a ``*``

    def transport(self) -> "LoopbackTransport":
        """A new participant."""
        return LoopbackTransport(self)

    def _add(self, table: dict, key: str, item) -> _Handle:
        with self.lock:
            table.setdefault(key, []).append(item)
            self.wild = self.wild or (table is self.subs and "*" in key)

        def remove():
            with self.lock:
                items = table.get(key, [])
                if item in items:
                    items.remove(item)
        return _Handle(remove)

    def deliver(self, key: str, payload: bytes, only=None) -> None:
        with self.lock:
            targets = list(self.subs.get(key, ()))
            for pattern in [k for k in self.subs if "*" in k] if self.wild else ():
                if _matches(pattern, key):  # (a watcher of every robot's key)
                    targets += self.subs[pattern]
        for owner, fn in targets:
            if only is None or owner is only:
                fn(payload)

    def set_token(self, key: str, delta: int) -> None:
        with self.lock:
            before = self.tokens.get(key, 0)
            self.tokens[key] = after = before + delta
            watchers = list(self.watchers.get(key, ()))
        if (before > 0) != (after > 0):
            for fn in watchers:
                fn(after > 0)


class LoopbackTransport(Transport):
    """One participant of a ``LoopbackHub`` (``Transport``'s methods)."""

    def __init__(self, hub: LoopbackHub) -> None:
        self.hub = hub
        self._handles: list[_Handle] = []
        self.closed = False

    def _keep(self, handle):
        self._handles.append(handle)
        return handle

    def publisher(self, key, *, lossy=False):
        def put(payload):
            self.put(key, payload)
        return put

    def put(self, key, payload, *, local=False):
        if not self.closed:
            self.hub.deliver(key, bytes(payload), self if local else None)

    def subscribe(self, key, callback):
        return self._keep(self.hub._add(self.hub.subs, key, (self, callback)))

    def channel(self, key):
        ch = _Channel(None)
        handle = self.hub._add(self.hub.subs, key, (self, ch.q.put))
        ch._close = handle.undeclare
        return self._keep(ch)

    def serve(self, key, answer):
        return self._keep(self.hub._add(self.hub.servers, key, answer))

    def query(self, key, timeout):
        with self.hub.lock:
            answers = [fn for k, fns in self.hub.servers.items() if _matches(key, k)
                       for fn in fns]
        return [bytes(p) for fn in answers for p in fn()]

    def token(self, key):
        self.hub.set_token(key, +1)
        return self._keep(_Handle(lambda: self.hub.set_token(key, -1)))

    def watch_alive(self, key, callback):
        handle = self.hub._add(self.hub.watchers, key, callback)
        with self.hub.lock:
            up = self.hub.tokens.get(key, 0) > 0
        if up:
            callback(True)
        return self._keep(handle)

    def alive(self, pattern, timeout):
        with self.hub.lock:
            return sorted(k for k, c in self.hub.tokens.items() if c > 0 and _matches(pattern, k))

    def close(self):
        self.closed = True
        handles, self._handles = self._handles, []
        for h in reversed(handles):
            h.undeclare()


class RobotThread:
    """A robot (``runtime.node.RobotNode``) on a thread of this process over a hub, as the
    launcher sees a robot process: ``poll``, ``returncode``, ``kill``, ``wait``. A kill ends
    the robot at its next wake-up (a quarter second at most), and its token vanishes with its
    transport, as a killed process's does."""

    pid = None
    #: why the robot crashed (an exception out of its run), if it did
    why = None

    def __init__(self, cfg, hub: LoopbackHub) -> None:
        from .node import RobotNode

        self.node = RobotNode(cfg, hub.transport())
        self.returncode = None
        self.thread = threading.Thread(target=self._run, name=f"robot-{cfg.robot}",
                                       daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            status = self.node.run()
        except BaseException as e:  # noqa: BLE001 - a robot's crash is its exit status
            self.why = f"{type(e).__name__}: {e}"
            status = 1
        self.returncode = status

    def poll(self):
        return self.returncode

    def kill(self) -> None:
        self.node.kill()

    send_signal = terminate = lambda self, sig=None: self.kill()  # noqa: E731

    def wait(self, timeout: float | None = None):
        import subprocess

        self.thread.join(timeout)
        if self.thread.is_alive():
            raise subprocess.TimeoutExpired(f"robot thread {self.thread.name}", timeout)
        return self.returncode
