"""``[safety]``: the robots' safety filter in a scenario (beyond the paper; off unless
``radius`` is given), and its check against the speed limit and the clock.

Examples
--------
>>> cfg = SafetyConfig(radius=0.25)
>>> cfg.model(max_speed=1.0, dt=0.05).sensing
0.35
"""

from __future__ import annotations

import math
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..errors import InputError
from ..model.barrier import Safety, sensing_radius

__all__ = ["SafetyConfig"]


class SafetyConfig(BaseModel):
    """``[safety]``: every robot filters the velocity it is about to fly so that it keeps
    ``radius`` (plus ``margin``) from each robot within ``sensing_radius``, inside ``arena``
    and under the speed limit (``robot.safety``). Sensing robots that are not ring neighbours
    is an assumption the paper does not make. ``polyform run --safety-radius`` and
    ``--sensing-radius`` replace the keys they name."""

    model_config = ConfigDict(extra="forbid", strict=False)

    radius: Optional[float] = Field(
        None, description="no two robots closer than this, m (none: no filter)")
    sensing_radius: Optional[float] = Field(
        None, description="each robot senses the robots within this, m (default: radius + "
                          "margin + 2 max_speed dt, the least for the guarantee)")
    margin: float = Field(0.0, description="kept beyond the radius, m: a body's lag, an "
                                           "instant's latency")
    arena: Optional[tuple[float, float, float, float]] = Field(
        None, description="x0, x1, y0, y1 in m: no robot leaves it (none: no walls)")

    @field_validator("radius", "sensing_radius", mode="before")
    @classmethod
    def _pos(cls, v, info):
        if v is None:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and v > 0):
            raise ValueError(f"{info.field_name} must be a finite number > 0, got {v}")
        return float(v)

    @field_validator("margin", mode="before")
    @classmethod
    def _margin(cls, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and v >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {v}")
        return float(v)

    @property
    def active(self) -> bool:
        return self.radius is not None

    def model(self, max_speed: Optional[float], dt: float) -> Optional[Safety]:
        """The filter's ``Safety`` for robots under ``max_speed`` on a clock of ``dt``, or
        None; refuses a sensing radius under the guarantee's least (naming it), and a filter
        without a speed limit (nothing bounds how far a robot it does not sense may come).

        Examples
        --------
        >>> SafetyConfig(radius=0.25, sensing_radius=0.3).model(1.0, 0.05)
        Traceback (most recent call last):
        ...
        polyformation.errors.InputError: safety.sensing_radius 0.3 m is under 0.35 m \
(radius + margin + 2 max_speed dt), the least for which the filter keeps the radius
        """
        if self.radius is None:
            return None
        if max_speed is None:
            raise InputError("[safety] needs a speed limit (perturbations.max_speed or "
                             "--max-speed): the filter's guarantee rests on it")
        keep = self.radius + self.margin
        least = round(sensing_radius(keep, float(max_speed), float(dt)), 12)
        sensing = least if self.sensing_radius is None else self.sensing_radius
        if sensing < least * (1 - 1e-12):
            raise InputError(f"safety.sensing_radius {sensing:g} m is under {least:g} m "
                             "(radius + margin + 2 max_speed dt), the least for which the "
                             "filter keeps the radius")
        try:
            return Safety(self.radius, sensing, self.margin, self.arena)
        except ValueError as err:
            raise InputError(f"[safety]: {err}") from None
