"""A robot process that freezes, and one that finds it was frozen: the part of
``runtime.node.RobotNode`` behind ``polyform swarm --freeze`` (and the halt before a
lockstep kill, ``--kill``: both take effect at exactly their instant).

A frozen process (``SIGSTOP``) sends nothing, not even Zenoh's keep-alives: once it has
been silent for the *silence limit* (the lease its session declares, ``NodeConfig.silence_s``)
the others' sessions close its links and its liveliness token vanishes, and its neighbours
repair the ring around it as they do around a killed robot. A robot that wakes after that
(``SIGCONT``, which it catches) finds it was stopped for 3/4 of the limit or more, from when
the others may have closed its links (since its watchdog, which ticks four times a second,
last ran), and ends with one line and exit status 3: its neighbours close the ring without
it, and nothing it says is taken by them. A process merely starved of CPU is not taken for a
stopped one.

Examples
--------
>>> from polyformation.runtime.node import RobotNode
>>> issubclass(RobotNode, Freezing)
True
"""

from __future__ import annotations

import os
import signal
import threading
import time

from .protocol import _Abort

__all__ = ["Freezing"]

#: How often a robot's watchdog ticks [s] (and pokes the robot awake).
TICK_S = 0.25
#: A session sends a keep-alive every quarter of its lease, so the others close its links
#: from 3/4 of the lease after its last word: a robot silent that long leaves the ring.
SILENT = 0.75
#: A router's client takes a token's end as a robot's (or the ground station's) only this
#: long after, once it knows it still holds its router: a router that went takes every
#: token with it, and they come back when it does [s].
GRACE_S = 0.1
#: How long a client waits, once its router is back, for the tokens it took with it [s].
BACK_S = 3.0


class Freezing:
    """``RobotNode``'s freezes and halts (it mixes this in): the node's ``cfg``,
    ``_report``, ``_event``, ``_pump``, ``_poke_now`` and ``_closing``."""

    _tick_at: float | None = None
    _slept: float = 0.0
    _armed: bool = False
    _pending_gone: dict

    def _maybe_gone(self, rid, t: float) -> None:
        """A neighbour's token (or the ground station's, ``rid == "launcher"``) went: at once
        for a peer; for a router's client, once ``_due_gone`` has checked that it is not
        the router that went."""
        if getattr(self.bus, "mode", "peer") != "client":
            return self._went(rid, t)
        self._pending_gone.setdefault(rid, [t, time.monotonic(), False, None])

    def _due_gone(self) -> None:
        """The tokens gone ``GRACE_S`` ago. One that went while this client still held its
        router is gone. One that went with the router is waited for while the router is
        away (at most ``wait_timeout``) and for ``BACK_S`` once it is back (the others
        reconnect too; a token back, ``here``, is no loss); then it is gone."""
        now = time.monotonic()
        for rid, p in list(self._pending_gone.items()):
            t, since, lost, back = p
            if now - since < GRACE_S:
                continue
            if not self.bus.connected():
                p[2] = True
                if now - since < self.cfg.wait_timeout:
                    continue
            elif lost:
                p[3] = back = now if back is None else back
                if now - back < BACK_S:
                    continue
            self._pending_gone.pop(rid, None)
            self._went(rid, t)

    def _went(self, rid, t: float) -> None:
        if rid == "launcher":
            self.launcher_gone = True
        else:
            self._gone(rid, t)

    def _tick(self) -> None:
        """The watchdog: poke the robot every ``TICK_S`` (and note when it last ran: a
        process stopped and continued was stopped from about then)."""
        self._tick_at = time.monotonic()
        while not self._closing.wait(TICK_S):
            self._tick_at = time.monotonic()
            self._poke_now()

    def _continued(self, *_) -> None:
        """``SIGCONT``: this process was stopped; for how long, from the watchdog's last
        tick before the stop."""
        if self._tick_at is not None:
            self._slept = max(self._slept, time.monotonic() - self._tick_at)

    def _check_awake(self) -> None:
        """End (``_Abort``, one line) if this process was stopped (``SIGSTOP``, then
        ``SIGCONT``) for 3/4 of the silence limit or more. (Only a stop is taken for one: a
        process merely starved of CPU is not.)"""
        limit = self.cfg.silence_s
        if not limit:
            return
        if not self._armed and threading.current_thread() is threading.main_thread():
            self._armed = True
            signal.signal(signal.SIGCONT, self._continued)
        gap = self._slept
        if gap > SILENT * limit:
            self._slept = 0.0
            self._event(what="dropped", instant=self.k, silent_s=round(gap, 3))
            raise _Abort(f"robot {self.id}: silent for {gap:.1f} s (its silence limit is "
                         f"{limit:g} s): its neighbours close the ring without it; stopping")

    def _fault_at(self, k: int) -> None:
        """Lockstep faults that take effect at exactly instant ``k``: a halt (for a kill)
        or a freeze."""
        if k == self.cfg.halt_at:
            self._halt(k)
        if k == self.cfg.freeze_at:
            self._freeze(k)

    def _halt(self, k: int) -> None:
        """A kill in lockstep: take no part in instant ``k`` or later; tell the launcher and
        wait for its ``SIGKILL``."""
        self._report("halted", k)
        self._event(what="halted", instant=k)
        t0 = time.monotonic()
        while not self.launcher_gone:
            if time.monotonic() - t0 > self.cfg.wait_timeout:
                raise _Abort(f"robot {self.id}: halted at instant {k} and was not killed "
                             f"within {self.cfg.wait_timeout:g} s")
            self._pump(0.05)
        raise _Abort(f"robot {self.id}: the launcher is gone; stopping")

    def _freeze(self, k: int) -> None:
        """Stop this process (``SIGSTOP``) before it sends instant ``k``, as ``kill -STOP``
        would, once the launcher has heard so; it goes on only if woken (``SIGCONT``)."""
        self._report("frozen", k, t=time.time())
        self._event(what="frozen", instant=k)
        time.sleep(0.05)  # (the report leaves before every thread stops)
        os.kill(os.getpid(), signal.SIGSTOP)
        self._check_awake()
