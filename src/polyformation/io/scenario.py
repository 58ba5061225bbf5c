"""Scenarios: the TOML schema (validated by pydantic), the built-in scenarios, and loading.

A scenario file::

    robots = 7
    vertices = [0, 2, 5]
    r_star = [[1, -2], [2, 2], [-3, 0]]     # or: polygon = [[x, y], ...] in ring order

    [estimation]
    strategy = "latest"        # latest | two-instant | two-instant-as-printed | echo | token
    alpha = 0.1
    dt = 1.0
    max_steps = 500000

    [formation]
    sigma = 1
    alpha = 0.3
    dt = 0.2
    tolerance = 1e-3
    max_steps = 2000

    [initial]
    seed = 0
    spread = 2.0               # uniform in [-spread, spread]^2
    # positions = "start.csv"  # n lines "x,y", relative to this file

Examples
--------
>>> sc = load_scenario("triangle-7")
>>> sc.robots, sc.vertices
(7, [0, 2, 5])
"""

from __future__ import annotations

import copy
import math
import sys
from pathlib import Path
from typing import Literal, Optional, Union

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from .. import defaults
from ..errors import InputError
from ..model.estimators import STRATEGIES
from ..model.formation_laws import FORMATION_LAWS
from ..model.perturb import Crash, Event, Perturbations
from ..model.ring import Ring, check_r_star, polygon_corners, r_star_from_polygon
from ..model.shapes import (
    auto_vertices,
    check_polygon,
    load_polygon_file,
    shape_polygon,
)
from ..model.topology import check_events
from .builtin import BUILTIN, BUILTIN_ABOUT, builtin_names
from .safety_config import SafetyConfig
from .scenario_edit import read_positions, replace_keys, with_formation_law

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "Scenario",
    "EstimationConfig",
    "FormationConfig",
    "InitialConfig",
    "PerturbationsConfig",
    "CrashConfig",
    "FlightConfig",
    "SafetyConfig",
    "BUILTIN",
    "BUILTIN_ABOUT",
    "builtin_names",
    "load_scenario",
    "scenario_data",
    "scenario_from_dict",
    "with_formation_law",
    "read_positions",
]

Strategy = str  # one of model.estimators.STRATEGIES


def _positive_finite(v: float, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{name} must be a number")
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {v}")
    return float(v)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False)


class EstimationConfig(_Strict):
    """``[estimation]``: parameters of the estimation phase (Section III)."""

    strategy: Strategy = Field(defaults.ESTIMATION_STRATEGY,
                               description="the counting strategy: " + STRATEGIES.help())
    alpha: float = Field(defaults.ESTIMATION_ALPHA, description="gain alpha (> 0)")
    dt: float = Field(defaults.ESTIMATION_DT, description="sampling interval in s (> 0)")
    max_steps: int = Field(defaults.ESTIMATION_MAX_STEPS, gt=0,
                           le=defaults.MAX_ESTIMATION_STEPS, description="step cap")
    stale_messages: Literal["reuse", "alternate"] = Field(
        "reuse", description="a lost message while counting: reuse the last value, or its "
                             "negation (the excitation alternates)")

    excitation: tuple[float, float] = Field(
        defaults.EXCITATION, description="virtual velocity [x, y] a counting vertex robot sends "
                                         "(m/s; alternates in sign; its size scales how far "
                                         "the robots move while counting)")
    smoothing: int = Field(1, ge=1, le=1_000_000,
                           description="average the demodulated measurement over about this "
                                       "many steps (1: the paper's single measurement)")

    @field_validator("alpha", "dt", mode="before")
    @classmethod
    def _pos(cls, v, info):
        return _positive_finite(v, info.field_name)

    @field_validator("strategy")
    @classmethod
    def _strategy(cls, v):
        return STRATEGIES.canonical(v)

    @field_validator("excitation")
    @classmethod
    def _exc(cls, v):
        if not all(math.isfinite(x) for x in v) or math.hypot(*v) == 0:
            raise ValueError(f"excitation must be a finite, non-zero [x, y], got {list(v)}")
        return v


class FormationConfig(_Strict):
    """``[formation]``: parameters of the formation phase (Section IV)."""

    sigma: Literal[1, 2] = Field(defaults.FORMATION_SIGMA, description="1: latest, 2: k-1")
    alpha: float = Field(defaults.FORMATION_ALPHA, description="gain alpha (> 0)")
    dt: float = Field(defaults.FORMATION_DT, description="sampling interval in s (> 0)")
    tolerance: float = Field(defaults.FORMATION_TOLERANCE, description="vertex error tolerance")
    max_steps: int = Field(defaults.FORMATION_MAX_STEPS, gt=0,
                           le=defaults.MAX_FORMATION_STEPS, description="steps simulated")
    law: str = Field("paper", description="the formation law, one of the registered ones: "
                                          + FORMATION_LAWS.help())
    beta: Optional[float] = Field(
        None, ge=0.0, lt=1.0, description="momentum of the fast law in [0, 1) (unset: with "
                                          "alpha unset too, the fastest gains for the "
                                          "longest chain)")

    @field_validator("alpha", "dt", "tolerance", mode="before")
    @classmethod
    def _pos(cls, v, info):
        return _positive_finite(v, info.field_name)

    @field_validator("law")
    @classmethod
    def _law(cls, v):
        return FORMATION_LAWS.canonical(v)


class InitialConfig(_Strict):
    """``[initial]``: initial positions (random by seed and spread, listed, or from a CSV
    file)."""

    seed: int = Field(defaults.INITIAL_SEED, description="random seed")
    spread: float = Field(defaults.INITIAL_SPREAD, description="half-width of the square")
    positions: Union[str, list[tuple[float, float]], None] = Field(
        None, description="n positions [[x, y], ...], or a CSV of n lines 'x,y' (relative path)")

    @field_validator("spread", mode="before")
    @classmethod
    def _pos(cls, v, info):
        return _positive_finite(v, info.field_name)


class FlightConfig(_Strict):
    """``[flight]``: how ``polyform fly`` flies the scenario (its flags ``--height``,
    ``--max-speed``, ``--arena``, ``--safety-radius``, ``--sensing-radius``, ``--no-filter``,
    ``--uris`` and ``--setpoint-hz`` replace the keys they name)."""

    height: float = Field(1.0, description="flight height in m")
    max_speed: float = Field(1.0, description="largest commanded speed allowed, m/s")
    arena: Optional[tuple[float, float, float, float]] = Field(
        None, description="x0, x1, y0, y1 in m: no drone may leave it (none: unbounded)")
    safety_radius: float = Field(0.25, description="no two drones closer than this, m")
    safety_filter: bool = Field(True, description="each drone filters its commanded velocity "
                                "to keep safety_radius + filter_margin from the drones it "
                                "senses (robot.safety; a [safety] table replaces it)")
    filter_margin: Optional[float] = Field(None, ge=0, allow_inf_nan=False, description=(
        "kept beyond the safety radius by the filter, m (default: the body's tracking lag, "
        "0 kinematic, 0.2 crazyflow and cflib)"))
    sensing_radius: Optional[float] = Field(None, gt=0, allow_inf_nan=False, description=(
        "the filter senses the drones within this, m (default: the least for its guarantee)"))
    uris: Optional[list[str]] = Field(None, description="one Crazyflie URI per robot (cflib)")
    setpoint_hz: float = Field(50.0, description="setpoints streamed per second")
    takeoff_s: float = Field(2.0, description="takeoff duration, s")
    hover_s: float = Field(2.0, description="hover before estimation and after formation, s")
    land_s: float = Field(2.0, description="landing duration, s")

    @field_validator("height", "max_speed", "safety_radius", "setpoint_hz", "takeoff_s",
                     "hover_s", "land_s", mode="before")
    @classmethod
    def _pos(cls, v, info):
        return _positive_finite(v, info.field_name)

    @field_validator("arena")
    @classmethod
    def _arena(cls, v):
        if v is not None:
            x0, x1, y0, y1 = v
            if not all(math.isfinite(a) for a in v) or not (x0 < x1 and y0 < y1):
                raise ValueError(f"arena must be finite x0 < x1, y0 < y1, got {list(v)}")
        return v


class CrashConfig(_Strict):
    """One crashed robot: it stops moving and stops answering at ``step``."""

    robot: int = Field(..., ge=0, description="robot id")
    step: int = Field(..., ge=0, description="instant of the crash, from the start of the run")


class PerturbationsConfig(_Strict):
    """``[perturbations]``: sensing noise, speed limit, late and lost messages, crashes
    (applied to every robot by the same law code; see docs/robustness-model.md)."""

    noise_position: float = Field(0.0, ge=0, allow_inf_nan=False,
                                  description="std of the noise on sensed relative positions [m]")
    noise_velocity: float = Field(0.0, ge=0, allow_inf_nan=False,
                                  description="std of the noise on received velocities [m/s]")
    max_speed: Optional[float] = Field(None, gt=0, allow_inf_nan=False,
                                       description="velocity saturation [m/s]")
    delay: int = Field(0, ge=0, le=defaults.MAX_DELAY, description="communication delay [steps]")
    loss: float = Field(0.0, ge=0, lt=1, allow_inf_nan=False,
                        description="probability that a message is lost")
    crashes: list[CrashConfig] = Field(default_factory=list,
                                       description="tables {robot, step} of crashed robots")
    seed: int = Field(0, ge=0, description="seed of the noise and the losses")
    silence_timeout: int = Field(
        defaults.SILENCE_TIMEOUT, ge=0, le=defaults.MAX_FORMATION_STEPS,
        description="instants without a message after which a robot treats a neighbour as "
                    "gone and the ring is repaired around it (0: never; > delay)")

    def model(self) -> Perturbations:
        """The engine's ``Perturbations``."""
        return Perturbations(self.noise_position, self.noise_velocity, self.max_speed,
                             self.delay, self.loss,
                             tuple(Crash(c.robot, c.step) for c in self.crashes), self.seed,
                             self.silence_timeout)


class Scenario(_Strict):
    """A whole scenario: ring, polygon, both phases, initial positions.

    The polygon is given by exactly one of ``r_star``, ``polygon``, ``shape`` (with ``radius``)
    and ``polygon_file``. ``vertices = "auto"`` places the vertex robots so that robots are
    spread along the edges in proportion to their lengths.
    """

    name: Optional[str] = Field(None, description="label used in outputs")
    robots: int = Field(..., description="number of robots n (>= 3)")
    vertices: Union[list[int], Literal["auto"]] = Field(
        ..., description='vertex robots in ring order, anchor first; or "auto"')
    r_star: Optional[list[tuple[float, float]]] = Field(
        None, description="desired r_i = q_{s_i} - q_{s_{i+1}}, one [x, y] per vertex robot")
    polygon: Optional[list[tuple[float, float]]] = Field(
        None, description="polygon vertex coordinates in ring order")
    shape: Optional[str] = Field(None, description='"regular:K", "star:K" or "star:K:RATIO"')
    radius: Optional[float] = Field(None, description="circumradius for shape (default 1)")
    polygon_file: Optional[str] = Field(
        None, description="CSV (x,y lines) or JSON file of vertex coordinates, relative path")
    estimation: EstimationConfig = Field(default_factory=EstimationConfig)
    formation: FormationConfig = Field(default_factory=FormationConfig)
    initial: InitialConfig = Field(default_factory=InitialConfig)
    perturbations: PerturbationsConfig = Field(default_factory=PerturbationsConfig)
    flight: FlightConfig = Field(default_factory=FlightConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    events: list[dict] = Field(
        default_factory=list,
        description="[[events]] tables, each with a formation `step` and one of `leave = ID`, "
                    "`join = {after = ID, position = [x, y]}`, `r_star = [...]`, "
                    "`vertices = [...]` (with `r_star` when their number changes)")
    base_dir: Optional[str] = Field(None, exclude=True, description="where relative paths start")
    _r_star: Optional[np.ndarray] = PrivateAttr(None)
    _events: list = PrivateAttr(default_factory=list)

    @field_validator("robots")
    @classmethod
    def _robots(cls, v):
        if v < 3:
            raise ValueError(f"robots must be >= 3, got {v}")
        if v > defaults.MAX_ROBOTS:
            raise ValueError(f"robots must be <= {defaults.MAX_ROBOTS:,}, got {v:,}")
        return v

    @field_validator("radius", mode="before")
    @classmethod
    def _radius(cls, v, info):
        return None if v is None else _positive_finite(v, info.field_name)

    def _path(self, name: str) -> Path:
        path = Path(name)
        if not path.is_absolute() and self.base_dir is not None:
            path = Path(self.base_dir) / path
        return path

    @model_validator(mode="after")
    def _check(self):
        given = [k for k in ("r_star", "polygon", "shape", "polygon_file")
                 if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of r_star, polygon, shape and polygon_file"
                             + (f" (got {', '.join(given)})" if given else ""))
        if self.radius is not None and self.shape is None:
            raise ValueError("radius goes with shape")
        if self.r_star is not None:
            r_star = np.asarray(self.r_star, dtype=float)
            corners = polygon_corners(r_star)
            if len(r_star) >= 3 and np.all(np.isfinite(r_star)):
                check_polygon(corners, source="r_star")
        else:
            if self.polygon is not None:
                poly = check_polygon(self.polygon, source="polygon")
            elif self.shape is not None:
                poly = shape_polygon(self.shape, 1.0 if self.radius is None else self.radius)
            else:
                poly = load_polygon_file(self._path(self.polygon_file))
            r_star = r_star_from_polygon(poly)
        if self.vertices == "auto":
            corners = polygon_corners(r_star)
            self.vertices = auto_vertices(self.robots, corners)
        ring = Ring(self.robots, tuple(self.vertices))  # raises InputError
        if len(r_star) != ring.m:
            key = given[0]
            raise InputError(f"{key} has {len(r_star)} entries but there are {ring.m} vertex "
                             "robots")
        self._r_star = check_r_star(r_star, ring.m)
        self._law_gains(ring)
        self.perturbations.model()  # one line for an impossible combination
        if self.perturbations.max_speed is not None or "flight" not in self.model_fields_set:
            self.safety_model()  # (a flight's [safety] is checked under the flight's limit)
        pos = self.initial.positions
        if isinstance(pos, list):
            if len(pos) != self.robots:
                raise InputError(f"initial.positions has {len(pos)} rows but there are "
                                 f"{self.robots} robots")
            if not np.all(np.isfinite(np.asarray(pos, dtype=float))):
                raise InputError("initial.positions must be finite")
        events = []
        for i, e in enumerate(self.events, 1):
            try:
                events.append(Event.make(e))
            except InputError as err:
                raise InputError(f"event {i}: {err}") from None
        check_events(ring, self._r_star, events, max_steps=self.formation.max_steps)
        for c in self.perturbations.crashes:
            if c.robot >= self.robots:
                raise InputError(f"perturbations.crashes: robot {c.robot} is not in the ring "
                                 f"(0..{self.robots - 1})")
        self._events = events
        return self

    def _law_gains(self, ring: Ring) -> None:
        """A law with gains left unset gets its fastest ones for the longest chain
        (``best_gains``; the fast law's: ``stability.fast_best_gains``): alpha = delta / dt,
        and beta for a law with momentum."""
        f = self.formation
        law = FORMATION_LAWS.get(f.law)
        if not law.momentum and f.beta is not None:
            with_beta = [x.name for x in FORMATION_LAWS if x.momentum]
            raise InputError(f"formation.beta goes with a law with momentum "
                             f"({', '.join(with_beta)}), not {f.law!r}")
        if law.best_gains is None:
            if law.momentum:
                f.beta = 0.0 if f.beta is None else f.beta
            return
        delta, beta = law.best_gains(int(ring.chain_sizes.max()))
        if "alpha" not in f.model_fields_set and f.beta is None:
            f.alpha = delta / f.dt
        if law.momentum and f.beta is None:
            f.beta = beta

    @property
    def is_mission(self) -> bool:
        """Whether the scenario needs the mission engine (perturbations, events or the
        safety filter)."""
        return bool(self._events) or self.perturbations.model().active or self.safety.active

    def safety_model(self):
        """The safety filter (``model.barrier.Safety``) under the scenario's speed limit and
        clock, or None."""
        return self.safety.model(self.perturbations.max_speed, self.formation.dt)

    def replace(self, changes: Optional[dict] = None, /, **keys) -> "Scenario":
        """A copy with some keys replaced, validated like the file; the one way a scenario is
        edited (the command's options, flights, swarms, comparisons and sweeps all use it).

        A keyword sets a top-level key; a table given as a dict is merged into the
        scenario's table (``formation={"max_steps": 100}`` keeps the other formation keys);
        ``changes`` takes dotted keys (``{"formation.max_steps": 100}``), as sweeps give them.
        ``formation={"law": ...}`` switches laws as ``with_formation_law`` does. ``None``
        values are left out, so optional command-line flags pass straight through.

        Examples
        --------
        >>> sc = load_scenario("triangle-7").replace(formation={"max_steps": 100})
        >>> sc.formation.max_steps, sc.formation.alpha
        (100, 0.3)
        >>> load_scenario("triangle-7").replace({"estimation.strategy": "two-instant"},
        ...                                     robots=9).estimation.strategy
        'two-instant'
        """
        data = self.model_dump(exclude_none=True)
        data = replace_keys(data, {**(changes or {}), **keys})
        return scenario_from_dict(data, source=self.name or "scenario", base_dir=self.base_dir)

    def with_perturbations(self, changes: dict) -> "Scenario":
        """A copy with some ``[perturbations]`` keys replaced (validated like the file)."""
        return self.replace(perturbations=changes)

    def event_list(self) -> list:
        """The validated events (``perturb.Event``), in the order given."""
        return list(self._events)

    def ring(self) -> Ring:
        """The scenario's ring."""
        return Ring(self.robots, tuple(self.vertices))

    def desired_r_star(self) -> np.ndarray:
        """``r*`` as an ``(m, 2)`` array (from whichever polygon key was given)."""
        return self._r_star.copy()

    def initial_positions(self) -> np.ndarray:
        """Initial positions ``(n, 2)``: the CSV file if given, else seeded uniform."""
        if isinstance(self.initial.positions, list):
            return np.array(self.initial.positions, dtype=float)
        if self.initial.positions is not None:
            return read_positions(self._path(self.initial.positions), self.robots)
        rng = np.random.default_rng(self.initial.seed)
        s = self.initial.spread
        return rng.uniform(-s, s, size=(self.robots, 2))


def _format_validation_error(err: ValidationError, source: str) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"] if not isinstance(p, int)) or "scenario"
    idx = [p for p in e["loc"] if isinstance(p, int)]
    if e["type"] == "extra_forbidden":
        section = ".".join(str(p) for p in e["loc"][:-1])
        where = f" in [{section}]" if section else ""
        return f"{source}: unknown key '{e['loc'][-1]}'{where}"
    msg = e["msg"]
    ctx = e.get("ctx") or {}
    inner = ctx.get("error")
    if isinstance(inner, Exception):
        msg = str(inner)
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    if e["type"] == "missing":
        return f"{source}: missing key '{loc}'"
    if loc == "scenario" or e["loc"] == ():
        return f"{source}: {msg}"
    at = f"[{idx[0]}]" if idx else ""
    return f"{source}: {loc}{at}: {msg}"


def scenario_with_options(scenario=None, shape=None, radius=None, polygon=None, robots=None,
                          vertices=None, perturbations=None, stale_messages=None,
                          max_steps=None, law=None, strategy=None) -> Scenario:
    """A scenario from a file or built-in name (or none: a ring of 12 robots), with the
    command line's polygon, ring and perturbation options applied (``replace_keys``). A new
    shape, polygon or robot count makes the vertex robots ``auto`` unless ``vertices`` is
    given (``"auto"`` or ``"0,4,8"``); ``law`` switches laws as ``with_formation_law`` does.

    Examples
    --------
    >>> sc = scenario_with_options("triangle-7", robots=9, law="fast")
    >>> sc.robots, sc.ring().vertices, sc.formation.law
    (9, (0, 3, 6), 'fast')
    >>> scenario_with_options(shape="regular:4", robots=8).ring().vertices
    (0, 2, 4, 6)
    """
    if scenario is None and shape is None and polygon is None:
        raise InputError("give a SCENARIO (TOML file or built-in name) or --shape / --polygon")
    if scenario is not None:
        data, source, base = scenario_data(scenario)
    else:
        name = shape if shape is not None else Path(polygon).stem
        data, source, base = {"name": name, "robots": 12, "vertices": "auto"}, "command line", None
    if shape is not None and polygon is not None:
        raise InputError("give --shape or --polygon, not both")
    if shape is not None or polygon is not None:
        for key in ("r_star", "polygon", "shape", "radius", "polygon_file"):
            data.pop(key, None)
        data["vertices"] = "auto"
        data.update({"shape": shape, "radius": radius} if shape is not None else
                    {"polygon_file": str(Path(polygon).resolve())})
    elif radius is not None:
        data["radius"] = radius
    if strategy is not None:
        strategy = STRATEGIES.canonical(strategy)
    if vertices not in (None, "auto"):
        try:
            vertices = [int(x) for x in vertices.split(",")]
        except ValueError:
            raise InputError(f"--vertices must be 'auto' or a comma-separated list of "
                             f"integers, got '{vertices}'") from None
    data = replace_keys(data, {"robots": robots, "perturbations": perturbations or {},
                               "estimation.stale_messages": stale_messages,
                               "estimation.strategy": strategy,
                               "formation.max_steps": max_steps, "formation.law": law,
                               "vertices": vertices}, source=source)
    return scenario_from_dict({k: v for k, v in data.items() if v is not None},
                              source=source, base_dir=base)


def scenario_from_dict(data: dict, source: str = "scenario", base_dir=None) -> Scenario:
    """Validate a scenario given as a dictionary (raises ``InputError`` with one line).

    Examples
    --------
    >>> scenario_from_dict({"robots": 6, "vertices": [0, 2, 4],
    ...                     "polygon": [[0, 0], [1, 0], [0, 1]]}).ring().chain_sizes.tolist()
    [2, 2, 2]
    """
    if not isinstance(data, dict):
        raise InputError(f"{source}: a scenario must be a table of keys")
    data = dict(data)
    if base_dir is not None:
        data["base_dir"] = str(base_dir)
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise InputError(_format_validation_error(err, source)) from None
    except InputError as err:
        raise InputError(f"{source}: {err}") from None


def scenario_data(spec) -> tuple[dict, str, Optional[Path]]:
    """The raw table of a built-in name or a TOML file, with its source label and folder.

    Examples
    --------
    >>> data, source, base = scenario_data("triangle-7")
    >>> data["vertices"], source, base
    ([0, 2, 5], 'triangle-7', None)
    """
    name = str(spec)
    if name in BUILTIN:
        return copy.deepcopy(BUILTIN[name]), name, None
    path = Path(name)
    if not path.exists():
        raise InputError(
            f"no scenario file '{name}' and no built-in of that name "
            f"(built-ins: {', '.join(BUILTIN)})"
        )
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: invalid TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {path}: {e}") from None
    if "base_dir" in data:
        raise InputError(f"{path}: unknown key 'base_dir'")
    return data, str(path), path.parent


def load_scenario(spec) -> Scenario:
    """A scenario from a built-in name, a TOML file path, a dict, or a ``Scenario``.

    Examples
    --------
    >>> load_scenario("hexagon-120").ring().chain_sizes.tolist()
    [20, 20, 20, 20, 20, 20]
    """
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, dict):
        return scenario_from_dict(spec)
    data, source, base = scenario_data(spec)
    return scenario_from_dict(data, source=source, base_dir=base)
