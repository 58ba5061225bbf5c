"""What a swarm is set up with before any robot starts: the scenario every robot is given,
the checks of its transport and options (one line each), the summary's description of the
transport, and the equal-chain rings of the tests and benchmarks."""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.scenario import load_scenario
from . import wire
from .capacity import check_capacity
from .transport import LOOPBACK, require_secured, require_zenoh

__all__ = ["Fault", "parse_fault", "equal_chains"]


@dataclass(frozen=True)
class Fault:
    """``--kill ROBOT@STEP``, ``--freeze ROBOT@STEP[+SECONDS]`` or ``--join AFTER@STEP``.
    STEP is an instant counted from the start (instant 0 is the first of the estimation
    phase), as ``run --crash`` counts; it must come after the phase switch. ``wake``: a frozen
    robot is woken (``SIGCONT``) that many seconds after it froze."""

    kind: str
    robot: int
    step: int
    wake: float | None = None


def parse_fault(kind: str, text: str) -> Fault:
    """``"3@200"`` -> ``Fault(kind, 3, 200)`` (one clear line if malformed).

    Examples
    --------
    >>> parse_fault("kill", "3@200")
    Fault(kind='kill', robot=3, step=200, wake=None)
    >>> parse_fault("freeze", "3@200+4.5").wake
    4.5
    """
    robot, at, step = text.partition("@")
    form = "ROBOT@STEP[+SECONDS]" if kind == "freeze" else "ROBOT@STEP"
    step, plus, wake = step.partition("+") if kind == "freeze" else (step, "", "")
    try:
        r, s = int(robot), int(step)
        w = float(wake) if plus else None
    except ValueError:
        raise InputError(f"--{kind} must be {form} with integers, got {text!r}") from None
    if not at or r < 0 or s < 0 or (w is not None and not 0 < w < 3600):
        raise InputError(f"--{kind} must be {form} with ROBOT, STEP >= 0 (and 0 < SECONDS < "
                         f"3600), got {text!r}")
    return Fault(kind, r, s, w)

def _spec(scenario, sc, log_dir: Path) -> str:
    """What every robot is given as its scenario: the file's absolute path, a built-in name,
    or the scenario written as JSON into the swarm's folder."""
    spec = scenario if isinstance(scenario, str) else None
    if spec is not None and Path(spec).exists():
        spec = str(Path(spec).resolve())
    if spec is None:
        spec = str(log_dir / "scenario.json")
        Path(spec).write_text(json.dumps(sc.model_dump(mode="json", exclude_none=True)))
    return spec


def _check_ros2(ros2: str | None, kind) -> str | None:
    """``--ros2``'s namespace, checked (one line: a bad name, the extra missing, a transport
    that is not Zenoh)."""
    if ros2 is None:
        return None
    from .ros2 import ready

    if not kind.processes:
        raise InputError("--ros2 goes with --transport zenoh (ROS 2 speaks Zenoh)")
    return ready(ros2)


def _check_transport(kind, robots: int, rate, zenoh_config, router=None, key=None,
                     hosts=None, ring_n: int = 0, silence=(None, None),
                     freeze: bool = False) -> None:
    """Whether this transport can run these robots so (one line if not)."""
    limit, _ = silence
    if limit is not None and not 0.5 <= limit < float("inf"):
        raise InputError(f"--silence must be at least 0.5 s, got {limit:g}")
    if kind.processes:
        check_capacity(robots)
        require_zenoh()
        if router is not None and zenoh_config is not None:
            raise InputError("--router and --zenoh-config: give the router in the file")
        if hosts is not None:
            _check_hosts(hosts, ring_n, router, zenoh_config)
        require_secured([router], key, zenoh_config)
        return
    for what, given in (("--rate", rate), ("--zenoh-config", zenoh_config),
                        ("--router", router), ("--hosts", hosts),
                        ("--freeze", True if freeze else None)):
        if given is not None:
            raise InputError(f"{what} is not for --transport {kind.name} (its robots run in "
                             "lockstep in this process)")


def _run_key(key_file, log_dir: Path):
    """``key_file``, or a key of the run's own written into ``log_dir``."""
    if key_file is not None:
        return key_file
    path = Path(log_dir) / "swarm.key"
    path.write_text(secrets.token_hex(32))
    return path


def _check_hosts(hosts: int, n: int, router, zenoh_config) -> None:
    from .hosts import hosts_available

    if not 1 <= hosts <= n:
        raise InputError(f"--hosts must be between 1 and the {n} robots, got {hosts}")
    if router is not None or zenoh_config is not None:
        raise InputError("--hosts makes a router on every host: no --router or "
                         "--zenoh-config with it")
    why = hosts_available()
    if why is not None:
        raise InputError(f"--hosts: {why}")


def _transport(kind, rate, zenoh_config, key_file, router=None, hosts=None) -> dict:
    if not kind.processes:
        return {"middleware": kind.name, "robots": "threads of one process",
                "time": "lockstep", "hmac": key_file is not None,
                "serializer": "msgpack (msgspec)", "schema": wire.SCHEMA}
    mode = "peer" if router is None else "client of the router"
    if hosts:
        mode = f"client of its host's router ({len(hosts)} simulated hosts)"
    return {"middleware": "zenoh", "mode": mode if zenoh_config is None else "config file",
            "endpoints": "from the file" if zenoh_config else hosts or router
            or f"tcp/{LOOPBACK}",
            "scouting": "off" if zenoh_config is None else "from the file",
            "time": "lockstep" if not rate else f"rate {rate:g} Hz",
            "hmac": key_file is not None, "serializer": "msgpack (msgspec)",
            "schema": wire.SCHEMA}


def equal_chains(robots: int, chains: int = 4, formation_steps: int = 2000, radius=3.0):
    """A scenario of ``robots`` robots in ``chains`` equal chains on a regular polygon
    (triangle-7's gains and spread): the rings of the swarm's tests and benchmarks.

    Examples
    --------
    >>> equal_chains(20).ring().chain_sizes.tolist()
    [5, 5, 5, 5]
    """
    from ..io.scenario import scenario_from_dict

    data = load_scenario("triangle-7").model_dump(mode="json", exclude_none=True)
    ang = np.arange(chains) * 2 * np.pi / chains
    poly = np.c_[np.cos(ang), np.sin(ang)] * radius
    data.update(name=f"ring-{robots}", robots=int(robots),
                vertices=[j * robots // chains for j in range(chains)],
                r_star=[list(poly[j] - poly[(j + 1) % chains]) for j in range(chains)])
    data["formation"]["max_steps"] = int(formation_steps)
    return scenario_from_dict(data, source=f"ring-{robots}")


