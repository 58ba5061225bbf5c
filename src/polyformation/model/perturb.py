"""What the real world does to the laws: noisy sensing, speed limits, late and lost messages,
crashed robots; and the events of a mission (robots leaving and joining, a new polygon, new
vertex robots).

These are plain descriptions, validated when made; ``mission.run_mission`` applies them. No I/O.

Examples
--------
>>> p = Perturbations(noise_position=0.01, loss=0.1)
>>> p.active, p.describe()
(True, 'position noise 0.01 m, loss 0.1')
>>> Event.make({"step": 10, "leave": 4}).describe()
'step 10: robot 4 leaves'
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import defaults
from ..errors import InputError

__all__ = ["Perturbations", "Crash", "Event", "EVENT_KINDS"]


def _number(value, name: str, *, minimum: float = 0.0, strict: bool = False,
            below: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be a number, got {value!r}")
    value = float(value)
    low_ok = value > minimum if strict else value >= minimum
    if not (math.isfinite(value) and low_ok and (below is None or value < below)):
        rng = "" if minimum == -math.inf else f" > {minimum:g}" if strict else f" >= {minimum:g}"
        if below is not None:
            rng += f" and < {below:g}"
        raise InputError(f"{name} must be a finite number{rng}, got {value:g}")
    return value


def _count(value, name: str, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise InputError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


@dataclass(frozen=True)
class Crash:
    """Robot ``robot`` stops moving and stops sending at instant ``step`` (counted from the start
    of the run); its neighbours still sense where it is."""

    robot: int
    step: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", _count(self.robot, "crash robot"))
        object.__setattr__(self, "step", _count(self.step, "crash step"))


@dataclass(frozen=True)
class Perturbations:
    """Imperfections applied to every robot through the same law code.

    Parameters
    ----------
    noise_position : float
        Standard deviation [m] of the Gaussian noise on each sensed relative position (each
        coordinate, each neighbour, each instant).
    noise_velocity : float
        Standard deviation [m/s] of the Gaussian noise on each velocity a robot receives.
    max_speed : float or None
        Velocity saturation [m/s]: a faster command is scaled down to this speed.
    delay : int
        Communication delay in steps: a message sent at instant ``k`` arrives at ``k + delay``.
    loss : float
        Probability that a message is lost (each message independently); the receiver keeps
        the last value it received.
    crashes : tuple of Crash
        Robots that stop moving and stop answering.
    seed : int
        Seed of the noise and of the losses.
    silence_timeout : int
        A robot that has heard nothing from a neighbour for this many instants treats it as
        gone, and the ring is repaired around it (0: never). Must exceed ``delay``.
    """

    noise_position: float = 0.0
    noise_velocity: float = 0.0
    max_speed: float | None = None
    delay: int = 0
    loss: float = 0.0
    crashes: tuple = field(default_factory=tuple)
    seed: int = 0
    silence_timeout: int = defaults.SILENCE_TIMEOUT

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "noise_position", _number(self.noise_position, "noise_position"))
        set_(self, "noise_velocity", _number(self.noise_velocity, "noise_velocity"))
        if self.max_speed is not None:
            set_(self, "max_speed", _number(self.max_speed, "max_speed", strict=True))
        set_(self, "delay", _count(self.delay, "delay"))
        if self.delay > defaults.MAX_DELAY:
            raise InputError(f"delay must be <= {defaults.MAX_DELAY} steps, got {self.delay}")
        set_(self, "loss", _number(self.loss, "loss", below=1.0))
        crashes = tuple(c if isinstance(c, Crash) else Crash(**c) for c in self.crashes)
        robots = [c.robot for c in crashes]
        if len(set(robots)) != len(robots):
            raise InputError(f"robot {next(r for r in robots if robots.count(r) > 1)} crashes "
                             "twice")
        set_(self, "crashes", crashes)
        set_(self, "seed", _count(self.seed, "perturbation seed"))
        set_(self, "silence_timeout", _count(self.silence_timeout, "silence_timeout"))
        if 0 < self.silence_timeout <= self.delay:
            raise InputError(f"silence_timeout must exceed the delay of {self.delay} instants "
                             f"(or be 0: never), got {self.silence_timeout}")

    @property
    def active(self) -> bool:
        """Whether anything differs from the paper's ideal setting."""
        return bool(self.noise_position or self.noise_velocity or self.max_speed is not None
                    or self.delay or self.loss or self.crashes)

    def describe(self) -> str:
        """One line for humans."""
        parts = []
        if self.noise_position:
            parts.append(f"position noise {self.noise_position:g} m")
        if self.noise_velocity:
            parts.append(f"velocity noise {self.noise_velocity:g} m/s")
        if self.max_speed is not None:
            parts.append(f"max speed {self.max_speed:g} m/s")
        if self.delay:
            parts.append(f"delay {self.delay} steps")
        if self.loss:
            parts.append(f"loss {self.loss:g}")
        parts += [f"robot {c.robot} crashes at step {c.step}" for c in self.crashes]
        return ", ".join(parts) or "none"

    def to_dict(self) -> dict:
        return {"noise_position": self.noise_position, "noise_velocity": self.noise_velocity,
                "max_speed": self.max_speed, "delay": self.delay, "loss": self.loss,
                "crashes": [{"robot": c.robot, "step": c.step} for c in self.crashes],
                "seed": self.seed, "silence_timeout": self.silence_timeout}


EVENT_KINDS = ("leave", "join", "r_star", "vertices")


def _xy(value, name: str) -> tuple[float, float]:
    if (isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2):
        raise InputError(f"{name} must be a pair [x, y], got {value!r}")
    x, y = (_number(v, name, minimum=-math.inf) for v in value)
    if max(abs(x), abs(y)) > 1e150:
        raise InputError(f"{name} must be within +-1e150 m, got {value!r}")
    return (x, y)


def _xy_list(value, name: str) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) == 0:
        raise InputError(f"{name} must be a list of [x, y] pairs, got {value!r}")
    return tuple(_xy(v, f"{name}[{i}]") for i, v in enumerate(value))


@dataclass(frozen=True)
class Event:
    """One event of a mission, at formation step ``step`` (step 0: the instant the last vertex
    robot finished its first estimate).

    Exactly one of: ``leave`` (a robot id), ``join`` (``after``: the robot id it joins behind,
    ``position``), ``r_star`` (a new polygon for the current vertex robots), ``vertices`` (new
    vertex robot ids in ring order, anchor first; with ``r_star`` when their number changes).
    Robots that join get the ids ``n, n + 1, ...`` in the order of their events.
    """

    step: int
    kind: str
    leave: int | None = None
    after: int | None = None
    position: tuple | None = None
    r_star: tuple | None = None
    vertices: tuple | None = None

    @classmethod
    def make(cls, data) -> "Event":
        """Validate one ``[[events]]`` table.

        Examples
        --------
        >>> Event.make({"step": 5, "join": {"after": 3, "position": [1, 2]}}).position
        (1.0, 2.0)
        """
        if isinstance(data, Event):
            return data
        if not isinstance(data, dict):
            raise InputError(f"an event must be a table, got {data!r}")
        data = dict(data)
        if "step" not in data:
            raise InputError("an event needs a 'step'")
        step = _count(data.pop("step"), "event step")
        kinds = [k for k in ("leave", "join", "vertices") if k in data]
        if not kinds and "r_star" in data:
            kinds = ["r_star"]
        if len(kinds) != 1:
            raise InputError(f"step {step}: give exactly one of leave, join, r_star "
                             f"and vertices (got {', '.join(kinds) or 'none'})")
        kind = kinds[0]
        allowed = {"leave": {"leave"}, "join": {"join"}, "r_star": {"r_star"},
                   "vertices": {"vertices", "r_star"}}[kind]
        extra = sorted(set(data) - allowed)
        if extra:
            raise InputError(f"step {step}: unknown key '{extra[0]}' for a {kind} "
                             "event")
        if kind == "leave":
            return cls(step, kind, leave=_count(data["leave"], "leave"))
        if kind == "join":
            j = data["join"]
            if not isinstance(j, dict) or set(j) != {"after", "position"}:
                raise InputError(f"step {step}: join must be a table with 'after' and "
                                 "'position'")
            return cls(step, kind, after=_count(j["after"], "join.after"),
                       position=_xy(j["position"], "join.position"))
        r_star = None if "r_star" not in data else _xy_list(data["r_star"], "r_star")
        if kind == "r_star":
            return cls(step, kind, r_star=r_star)
        v = data["vertices"]
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
            raise InputError(f"step {step}: vertices must be a list of robot ids")
        return cls(step, kind, vertices=tuple(_count(x, "vertices[]") for x in v), r_star=r_star)

    def describe(self) -> str:
        """One line for humans."""
        if self.kind == "leave":
            what = f"robot {self.leave} leaves"
        elif self.kind == "join":
            what = f"a robot joins after robot {self.after} at {list(self.position)}"
        elif self.kind == "r_star":
            what = f"new polygon ({len(self.r_star)} vertices)"
        else:
            what = f"new vertex robots {list(self.vertices)}"
        return f"step {self.step}: {what}"

    def to_dict(self) -> dict:
        out: dict = {"step": self.step}
        if self.kind == "leave":
            out["leave"] = self.leave
        elif self.kind == "join":
            out["join"] = {"after": self.after, "position": list(self.position)}
        if self.kind == "vertices":
            out["vertices"] = list(self.vertices)
        if self.r_star is not None:
            out["r_star"] = [list(p) for p in self.r_star]
        return out
