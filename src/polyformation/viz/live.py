"""A run served live to Foxglove (or Lichtblick) over its WebSocket protocol while it runs
(``polyform run --live``; extra ``live``: foxglove-sdk): the channels of ``viz.record``
(``/robots``, ``/scene``, ``/formation``, ``/estimates``, ``/log``), each frame as the engine
keeps it, paced to the run's own time (``speed`` times real time; 0: as fast as it runs).

The engines call ``frame`` for every frame they keep (``progress.frame``: the estimation and
the formation phase of the ring engine, the mission engine); the view turns the phase's own
instant into the run's time, follows a mission's ring as it changes, and keeps a robot that
left where it was last seen (marked gone). The counts and events go out when the run ends
(``finish``). A client that connects late is sent the latest message of each channel.

Serving is on 127.0.0.1 unless another host is given; nothing is needed for the core.

Examples
--------
>>> view = LiveView(load_scenario("triangle-7"), port=0, speed=0)  # doctest: +SKIP
>>> run_scenario("triangle-7", progress=view.progress(None))  # doctest: +SKIP
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError
from .channels import FLOWN_COLOUR, SETPOINT_COLOUR, Channels
from .record import _require, first_run, placed, program_events

__all__ = ["LiveView", "Watched", "parse_endpoint"]


def parse_endpoint(text: str | None, default_port: int = 8765) -> tuple[str, int]:
    """``HOST:PORT``, ``PORT`` or nothing (``127.0.0.1:8765``) as ``(host, port)``; one line
    on a bad one.

    Examples
    --------
    >>> parse_endpoint(None), parse_endpoint("9000"), parse_endpoint("0.0.0.0:8000")
    (('127.0.0.1', 8765), ('127.0.0.1', 9000), ('0.0.0.0', 8000))
    """
    if not text:
        return "127.0.0.1", default_port
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise InputError(f"--live takes HOST:PORT or PORT, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise InputError(f"--live port must be in 0..65535, got {p}")
    return host or "127.0.0.1", p


def _listener(channels: Channels):
    """A server listener that sends a client that subscribes the latest message of the
    channel (so a client that connects late sees the latest state), and counts the
    subscriptions the server holds (``subscriptions``)."""
    import foxglove

    class Listener(foxglove.ServerListener):
        subscriptions = 0

        def on_subscribe(self, client, channel) -> None:
            Listener.subscriptions += 1
            last = channels.latest.get(channel.topic)
            if last is not None:
                ch, msg, ns = last
                ch.log(msg, log_time=ns)

        def on_unsubscribe(self, client, channel) -> None:
            Listener.subscriptions -= 1

    return Listener()


class LiveView:
    """A Foxglove WebSocket server for one run of ``scenario`` (``port`` 0: any free one,
    then ``port``), paced at ``speed`` times real time; at most ``max_rate`` frames a second
    of wall time are sent (a run faster than real time sends the latest when one is due;
    ``None``: every frame, with room for all of them in each client's queue: the server
    drops a slow client's oldest messages once its queue of ``backlog`` is full)."""

    def __init__(self, scenario, host: str = "127.0.0.1", port: int = 8765,
                 speed: float = 1.0, max_rate: float | None = 30.0,
                 backlog: int | None = None, flight: bool = False) -> None:
        foxglove = _require("foxglove", "live", "--live")
        if speed < 0:
            raise InputError(f"--live-speed must be >= 0, got {speed}")
        self.ctx = foxglove.Context()
        self.channels = Channels(self.ctx, flight=flight)
        self.listener = _listener(self.channels)
        try:
            self.server = foxglove.start_server(
                name=f"polyformation: {scenario.name or 'run'}", host=host, port=port,
                context=self.ctx, server_listener=self.listener,
                message_backlog_size=backlog or (1024 if max_rate is not None else 1 << 17))
        except Exception as e:  # the SDK's own error for a port in use or a bad host
            raise InputError(f"cannot serve the live view on {host}:{port}: {e}") from None
        self.speed = float(speed)
        ring = scenario.ring()
        self.ring = {"order": list(range(ring.n)), "vertices": list(ring.vertices),
                     "r_star": scenario.desired_r_star().tolist()}
        self.held = None
        self.offset, self.last_est, self.last_t = 0.0, None, -1.0
        self.phase = None
        self.frames = 0
        self.wall0 = time.monotonic()
        self.min_gap = 0.0 if max_rate is None else 1.0 / max_rate
        self.sent_at, self.pending = -np.inf, None
        self.flight_phase, self.setpoint_at = None, -np.inf

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def subscriptions(self) -> int:
        """The channel subscriptions the server holds now (every client's, together)."""
        return self.listener.subscriptions

    def progress(self, inner):
        """The progress callback for the engines: ``inner``'s (``None``: none), with this
        view's ``frame``."""
        return Watched(inner, [self])

    def frame(self, phase: str, k: int, dt: float, q, topology=None,
              mission: bool = False, t: float | None = None) -> None:
        """A frame the engine keeps: instant ``k`` of ``phase`` (``estimation``,
        ``formation``, ``re-counting``), positions ``q`` ``(n, 2)`` (a batch: its first run),
        the ring as it is (a mission's ``topology``; a mission's instants count from its
        start). ``t``: the frame's time [s] where the caller keeps its own clock (a flight)."""
        q = first_run(q)
        if not mission and phase == "formation" and self.phase == "estimation":
            self.offset = self.last_est  # the formation starts where the estimation ended
        if t is None:
            t = (0.0 if mission else self.offset) + k * dt
        if phase == "estimation":
            self.last_est = t
        self.phase = phase
        if t <= self.last_t:  # (a phase's closing frame, kept again)
            return
        self.last_t = t
        self._pace(t)
        now = time.monotonic()
        if now - self.sent_at < self.min_gap:  # not due: kept in case it is the last
            self.pending = (t, phase, q, topology)  # (the engines hand over copies)
            return
        self.sent_at, self.pending = now, None
        self._send(t, phase, q, topology)

    def _send(self, t: float, phase: str, q, topology) -> None:
        ring = topology or self.ring
        if self.held is None or self.held.shape != q.shape:
            self.held = q.copy()
        seen = np.isfinite(q).all(axis=1)
        self.held[seen] = q[seen]
        gone, target = placed(self.held, ring)
        self.last_ring, self.last_target = ring, target
        # (at most ``max_rate`` frames a second go out: each with its scene, the ring's edges
        # drawn where the robots are)
        self.channels.frame(t, phase, self.held, ring["order"], ring["vertices"], target,
                            gone, scene=True if self.min_gap > 0 else None)
        self.frames += 1

    def _pace(self, t: float) -> None:
        if self.speed > 0:
            wait = self.wall0 + t / self.speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    def setpoint(self, t: float, phase: str, ref, flown) -> None:
        """A flight's setpoint at ``t`` [s] of the flight's clock: where the drones are told
        to be and where they are ``(n, 3)``; a log line where a phase begins. At most
        ``max_rate`` a second are sent."""
        if phase != self.flight_phase:
            self.flight_phase = phase
            self.event({"kind": "event", "t": float(t), "what": f"flight: {phase}"})
        self._pace(t)
        now = time.monotonic()
        if now - self.setpoint_at < self.min_gap:
            return
        self.setpoint_at = now
        self.channels.points(self.channels.setpoints, t, np.asarray(ref, dtype=float),
                             SETPOINT_COLOUR)
        self.channels.points(self.channels.flown, t, np.asarray(flown, dtype=float),
                             FLOWN_COLOUR)

    def event(self, e: dict) -> None:
        """A count or an event (``viz.record.Channels.event``), sent now."""
        self.channels.event(e)

    def finish(self, result=None) -> None:
        """The last frame if it was not sent, its scene, and the run's counts and events
        (a ``result``'s, with their own times), once it has ended."""
        if self.pending is not None:
            self._send(*self.pending)
            self.pending = None
        if self.held is not None:  # (a frame was sent)
            self.channels.scene_now(self.last_t, self.held, self.last_ring["order"],
                                    self.last_target)
        for e in program_events(result) if result is not None else ():
            self.channels.event(e)

    def close(self) -> None:
        self.server.stop()


class Watched:
    """A progress callback (``inner``'s, or none) that also hands the engines' frames, a
    flight's setpoints and events to every one of ``views`` that has them (a live view, a
    ROS 2 bridge); what a view offers besides (``stop_requested``, ``wait_start``) is reached
    through it.

    Examples
    --------
    >>> class Count:
    ...     frames = 0
    ...     def frame(self, *a, **k): Count.frames += 1
    >>> w = Watched(None, [Count(), None])
    >>> w.frame("formation", 0, 0.1, [[0.0, 0.0]]); Count.frames
    1
    """

    def __init__(self, inner, views) -> None:
        self.inner, self.views = inner, [v for v in views if v is not None]
        if len(self.views) == 1:  # (the engines call it at every frame they keep)
            self.frame = self.views[0].frame

    def __call__(self, n: int) -> None:
        if self.inner is not None:
            self.inner(n)

    def frame(self, *args, **kwargs) -> None:
        for v in self.views:
            v.frame(*args, **kwargs)

    def setpoint(self, *args) -> None:
        for v in self.views:
            if hasattr(v, "setpoint"):
                v.setpoint(*args)

    def event(self, e: dict) -> None:
        for v in self.views:
            v.event(e)

    def __getattr__(self, name):  # ``set_total`` of the inner one, ``stop_requested``, ...
        for v in self.views:
            if hasattr(v, name):
                return getattr(v, name)
        if self.inner is None:
            raise AttributeError(name)
        return getattr(self.inner, name)
