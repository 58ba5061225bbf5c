"""Simulated hosts on one machine: Linux network namespaces, each with its own address on a
bridge that joins them (a veth pair each), as ``polyform swarm --hosts K`` runs a swarm
across K "machines": a Zenoh router per host, its robots clients of it, the routers linked
to each other, every message between hosts crossing the bridge.

Making them needs root and iproute2 (``ip netns``). Everything made is named after this
process (``polyform-<pid>-<tag>-h<i>``, bridge ``pf<tag>b``) and removed by ``close`` (also
when a run fails); what a killed process left behind is removed by the next one
(``sweep_stale``).

Examples
--------
>>> with SimulatedHosts(2) as hosts:     # doctest: +SKIP
...     hosts.address(1)
'10.213.7.2'
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

from ..errors import InputError

__all__ = ["SimulatedHosts", "hosts_available", "sweep_stale"]

#: The port every host's router listens on (each host has its own address).
ROUTER_PORT = 7447
#: The third octet of a namespace subnet is drawn from this range (10.213.X.0/24).
SUBNET = "10.213"
_NS = re.compile(r"^polyform-(\d+)-([0-9a-f]{4})-h\d+$")


def hosts_available() -> str | None:
    """Why simulated hosts cannot be made here (``None``: they can).

    Examples
    --------
    >>> hosts_available() is None or isinstance(hosts_available(), str)
    True
    """
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "simulated hosts are network namespaces: they need root"
    if shutil.which("ip") is None:
        return "simulated hosts need iproute2 (the ip command)"
    return None


def _ip(*args: str, ns: str | None = None, check: bool = True) -> str:
    cmd = ["ip", *(("netns", "exec", ns, "ip") if ns else ()), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=10)
    if check and done.returncode != 0:
        raise InputError(f"could not make the simulated hosts: {' '.join(cmd)}: "
                         f"{done.stderr.strip() or 'failed'}")
    return done.stdout


def _namespaces() -> list[str]:
    out = _ip("netns", "list", check=False)
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale() -> list[str]:
    """Remove the namespaces and bridges that a process now dead left behind; their names.

    Examples
    --------
    >>> isinstance(sweep_stale(), list)  # doctest: +SKIP
    True
    """
    if hosts_available() is not None:
        return []
    gone = []
    for ns in _namespaces():
        m = _NS.match(ns)
        if m and not _alive(int(m.group(1))):
            _ip("netns", "delete", ns, check=False)
            _ip("link", "delete", f"pf{m.group(2)}b", check=False)
            gone.append(ns)
    return gone


class SimulatedHosts:
    """``count`` network namespaces on one bridge, each with address ``address(i)``; the
    bridge (this process's side) has ``gateway``. ``prefix(i)`` runs a command on host ``i``.
    Made on ``open`` (or ``with``), removed on ``close``."""

    def __init__(self, count: int) -> None:
        if count < 1:
            raise InputError(f"--hosts must be >= 1, got {count}")
        if count > 200:
            raise InputError(f"--hosts must be <= 200 (one /24 subnet), got {count}")
        why = hosts_available()
        if why is not None:
            raise InputError(f"--hosts: {why}")
        self.count = count
        self.tag = secrets.token_hex(2)
        self.bridge = f"pf{self.tag}b"
        self.names = [f"polyform-{os.getpid()}-{self.tag}-h{i}" for i in range(count)]
        self.subnet = None
        self.made: list[str] = []
        self.proto = "tcp"  # the routers' (``start_routers``)

    def address(self, i: int) -> str:
        """Host ``i``'s address."""
        return f"{self.subnet}.{i + 1}"

    @property
    def gateway(self) -> str:
        """The bridge's address: this process's way to every host."""
        return f"{self.subnet}.254"

    def prefix(self, i: int) -> list[str]:
        """What runs a command on host ``i`` (``ip netns exec`` execs it: same pid)."""
        return ["ip", "netns", "exec", self.names[i]]

    def router(self, i: int) -> str:
        """The endpoint of host ``i``'s router."""
        return f"{self.proto}/{self.address(i)}:{ROUTER_PORT}"

    def start_routers(self, log_dir, timeout: float = 15.0, zenoh_config=None,
                      proto: str = "tcp") -> list:
        """A ``polyform router`` on every host, linked to every host's router before it,
        each started once the one before listens; the processes (stderr in ``log_dir``).
        ``zenoh_config`` and ``proto``: the routers' configuration file and link (``tls``
        with the certificates the file names)."""
        self.proto = proto
        procs: list = []
        try:
            for i in range(self.count):
                cmd = [*self.prefix(i), sys.executable, "-m", "polyformation", "router",
                       "--listen", self.router(i)]
                for j in range(i):
                    cmd += ["--connect", self.router(j)]
                if zenoh_config is not None:
                    cmd += ["--zenoh-config", str(zenoh_config)]
                with open(Path(log_dir) / f"router-h{i}.stderr", "wb") as err:
                    procs.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                                  stdout=subprocess.DEVNULL, stderr=err,
                                                  start_new_session=True))
                self._wait_listening(i, procs[-1], timeout)
        except BaseException:
            for p in procs:
                p.kill()
                p.wait()
            raise
        return procs

    def _wait_listening(self, i: int, proc, timeout: float) -> None:
        t_end = time.monotonic() + timeout
        while True:
            if proc.poll() is not None:
                raise InputError(f"host {i}'s router ended at start (exit status "
                                 f"{proc.returncode})")
            try:
                with socket.create_connection((self.address(i), ROUTER_PORT), timeout=0.2):
                    return
            except OSError:
                if time.monotonic() > t_end:
                    raise InputError(f"host {i}'s router did not listen within "
                                     f"{timeout:g} s") from None
                time.sleep(0.05)

    def cut(self, i: int, down: bool = True) -> None:
        """Cut host ``i`` off the bridge (its link down; ``down=False``: mend it). What is on
        the way waits in its sockets, as when a cable is pulled."""
        _ip("link", "set", f"pf{self.tag}v{i}", "down" if down else "up")

    def _free_subnet(self) -> str:
        used = _ip("-4", "-o", "addr", "show", check=False)
        for _ in range(64):
            s = f"{SUBNET}.{secrets.randbelow(250) + 1}"
            if f" {s}." not in used:
                return s
        raise InputError("could not make the simulated hosts: no free 10.213.X.0/24 subnet")

    def open(self) -> "SimulatedHosts":
        sweep_stale()
        self.subnet = self._free_subnet()
        try:
            _ip("link", "add", self.bridge, "type", "bridge")
            self.made.append(self.bridge)
            _ip("addr", "add", f"{self.gateway}/24", "dev", self.bridge)
            _ip("link", "set", self.bridge, "up")
            for i, ns in enumerate(self.names):
                _ip("netns", "add", ns)
                self.made.append(ns)
                outside, inside = f"pf{self.tag}v{i}", f"pf{self.tag}i{i}"
                _ip("link", "add", outside, "type", "veth", "peer", "name", inside)
                _ip("link", "set", inside, "netns", ns)
                _ip("link", "set", outside, "master", self.bridge)
                _ip("link", "set", outside, "up")
                _ip("addr", "add", f"{self.address(i)}/24", "dev", inside, ns=ns)
                _ip("link", "set", inside, "up", ns=ns)
                _ip("link", "set", "lo", "up", ns=ns)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Remove every namespace and the bridge (their veth pairs go with them)."""
        for name in reversed(self.made):
            if name == self.bridge:
                _ip("link", "delete", name, check=False)
            else:
                _ip("netns", "delete", name, check=False)
        self.made = []

    def __enter__(self) -> "SimulatedHosts":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()
