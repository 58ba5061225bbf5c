"""A robot process joining a running ring (``polyform swarm --join``): the part of
``runtime.node.RobotNode`` that starts a robot between robot ``join_after`` and its
successor at instant ``join_at`` (in lockstep, where both hold that instant for it; on the
wall clock, a little ahead of where they are) and asks both to take it.

Examples
--------
>>> from polyformation.runtime.node import RobotNode
>>> issubclass(RobotNode, Joining)
True
"""

from __future__ import annotations

import time

import numpy as np

from . import wire
from .protocol import _Abort, _Neighbour

__all__ = ["Joining"]


class Joining:
    """``RobotNode``'s join (it mixes this in): the robot's own transport, clocks and
    neighbours are the node's (``pred``, ``succ``, ``bus``, ``keys``, ``cfg``, ``_pump``,
    ``_fetch``, ``_watch``, ``_control_now``, ``_report``, ``_event``)."""

    def _join(self) -> None:
        """Join behind robot ``join_after`` at instant ``join_at``: wait for its message of
        that instant and its successor's (both hold there for this robot in lockstep), start
        at the midpoint of their positions, and ask both to take this robot from then on."""
        a, J = self.pred, self.cfg.join_at
        if self.cfg.rate_hz:  # on the wall clock nobody holds: join a little ahead instead
            return self._join_on_the_clock()

        def msg_at(nb, what):
            t0 = heard = time.monotonic()
            last, asked = None, t0
            while J not in nb.msgs:
                now = time.monotonic()
                if nb.last is not None and (last is None or nb.last.step > last):
                    last, heard = nb.last.step, now
                if nb.last is not None and nb.last.step > J:
                    raise _Abort(f"robot {self.id}: {what} is past the join instant {J} "
                                 f"(at {nb.last.step})")
                limit = self.cfg.startup_s if last is None else self.cfg.wait_timeout
                if now - heard > limit or self.launcher_gone:
                    raise _Abort(f"robot {self.id}: {what} never reached the join instant {J}")
                if now - asked > 0.5:
                    asked = now
                    self._fetch(nb)
                    if self.K is None:
                        self._control_now()
                self._pump(0.05)
            return nb.msgs[J]

        ma = msg_at(a, f"robot {a.id}")
        if self.K is None:
            self._control_now()
        if self.K is None or J <= self.K:  # robots wait for the switch's word before it
            self._report("early", J)
            raise _Abort(f"robot {self.id}: a join at instant {J} is not after the phase "
                         "switch")
        self._take_successor(ma.succ)
        ms = msg_at(self.succ, f"robot {ma.succ}")
        self._ask_to_join(J, 0.5 * (np.asarray(ma.q) + np.asarray(ms.q)))

    def _join_on_the_clock(self) -> None:
        """``_join`` for a robot on the wall clock: once robot ``join_after`` is close to the
        join instant, ask it and its successor to take this robot from an instant a little
        ahead of where they are."""
        a, J = self.pred, self.cfg.join_at
        t_end = time.monotonic() + self.cfg.startup_s + self.cfg.wait_timeout
        while self.K is None or a.last is None or a.last.step < J - 8:
            if time.monotonic() > t_end or self.launcher_gone:
                raise _Abort(f"robot {self.id}: robot {a.id} never reached the join instant")
            if self.K is None:
                self._control_now()
            self._pump(0.05)
        last = a.last
        self._take_successor(last.succ)
        s_last = self.succ.last
        self._ask_to_join(max(J, last.step + 4),
                          0.5 * (np.asarray(last.q) + np.asarray(s_last.q if s_last else last.q)))

    def _take_successor(self, rid: int) -> None:
        """The joiner's successor-to-be: watch it and fetch its recent messages."""
        self.succ = _Neighbour(rid)
        self._watch(self.succ)
        self._fetch(self.succ)

    def _ask_to_join(self, k0: int, q) -> None:
        """Start at ``q`` and ask both new neighbours to take this robot from instant ``k0``
        (the successor first: in lockstep both hold that instant for it)."""
        self.q = np.asarray(q, dtype=float)
        for rid, side in ((self.succ.id, "pred"), (self.pred.id, "succ")):
            msg = wire.Join(swarm=self.keys.swarm, sender=self.id, step=k0, side=side,
                            q=(float(self.q[0]), float(self.q[1])))
            self.bus.put(self.keys.join(rid), wire.encode(msg, self.cfg.key))
        self.k = k0
        self._joining = False
        self._event(what="joined", instant=k0, after=self.pred.id, before=self.succ.id,
                    q=self.q.tolist())
