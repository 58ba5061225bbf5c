"""A robot's record handed over at the end: the part of ``runtime.node.RobotNode`` that lets a
ground station on another host (``polyform ground``) gather the run as ``polyform swarm``
gathers it from its robots' log files.

A robot started by hand (``polyform robot``, not by a launcher that reads its log folder)
keeps its log rows in memory too. At the end it answers for its record (``wire.Log``,
signed like every message) on its own log key, says it is ready (a ``record`` report with
its exit status), and stays until the ground station says it has it (a ``collected``
announcement naming it), the ground station is gone, or ``wait_timeout`` has passed.

Examples
--------
>>> from polyformation.runtime.node import RobotNode
>>> issubclass(RobotNode, HandOver)
True
"""

from __future__ import annotations

import json
import time

from . import wire

__all__ = ["HandOver"]



class HandOver:
    """``RobotNode``'s hand-over (it mixes this in): the node's ``cfg``, ``bus``, ``keys``,
    ``events``, ``launcher_gone``, ``_report`` and ``box``."""

    _rows: bytearray | None = None

    def _keep_rows(self) -> None:
        if self.cfg.hand_over:
            self._rows = bytearray()

    def _hand_over(self, status: int, summary: dict) -> None:
        """Answer for this robot's record until the ground station has it (or is gone, or
        ``wait_timeout`` s have passed)."""
        if not self.cfg.hand_over or self.bus is None:
            return
        record = wire.encode(wire.Log(swarm=self.keys.swarm, sender=self.id,
                                      rows=bytes(self._rows or b""),
                                      events=json.dumps(self.events), end=json.dumps(summary)),
                             self.cfg.key)
        try:
            q = self.bus.serve(self.keys.log(self.id), lambda: [record])
            self._report("record", self.k, status)
        except Exception:  # noqa: BLE001 - the session is already broken
            return
        t_end = time.monotonic() + self.cfg.wait_timeout
        collected = False
        while not collected and not self.launcher_gone and time.monotonic() < t_end:
            for kind, rid, data in self.box.take(0.05):
                self.launcher_gone |= kind == "gone" and rid == "launcher"
                if kind == "control":
                    msg = wire.decode(data, self.cfg.key)
                    collected |= (isinstance(msg, wire.Control) and msg.kind == "collected"
                                  and msg.step == self.id and msg.swarm == self.keys.swarm)
        try:
            q.undeclare()
        except Exception:  # noqa: BLE001 - closing anyway
            pass
