"""One summary schema for every result: a run of the paper's two phases, a mission, a swarm
of robot processes and a flight all answer ``summary()`` with the same core keys, meaning the
same thing (``CORE``), under a ``kind`` that says which extra keys follow; ``--json`` prints
it and the command's printer reads it (``cli.printing.print_result``).

A result is anything with ``summary()`` and ``save(directory, figures=True)`` (``Result``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

__all__ = ["SCHEMA", "KINDS", "CORE", "Result", "summary_of", "check_summary"]

#: The version of this schema (a summary carries it as ``schema``).
SCHEMA = 1
#: What a summary can be of.
KINDS = ("run", "mission", "swarm", "flight")
#: The keys every summary has, and what each means.
CORE = {
    "kind": "what ran: " + ", ".join(KINDS),
    "schema": "the version of this schema",
    "scenario": "the scenario's name",
    "robots": "robots in the ring at the end",
    "vertices": "the vertex robots at the end, in ring order",
    "chains": "the chains at the end: from, to, robots, the last estimate, the instant it "
              "stopped (null: none)",
    "estimation_strategy": "the counting strategy (null: the estimation was skipped)",
    "estimation_steps": "instants before the formation started (the phase switch)",
    "formation_law": "the formation law",
    "formation_gains": "the formation law's gains (alpha, beta, sigma, dt)",
    "formation_converged_step": "the formation's instant from which the vertex error stayed "
                                "within tolerance (counted from the switch; null: never)",
    "final_vertex_error": "the largest vertex robot's error at the end [m]",
    "stable": "whether every chain's parameters were stable (false: forced)",
    "backend": "what executed each phase: {estimation, formation}",
}


@runtime_checkable
class Result(Protocol):
    """What every run returns (``RunResult``, ``MissionResult``, ``SwarmResult``,
    ``FlightResult``)."""

    def summary(self) -> dict:
        """The JSON object of the command's ``--json`` (``CORE`` keys first)."""

    def save(self, directory, figures: bool = True):
        """Write the result's files into ``directory``; the paths written."""


def summary_of(kind: str, core: dict, **extra) -> dict:
    """A summary of ``kind``: the core keys (each of ``CORE`` but ``kind`` and ``schema``, in
    ``CORE``'s order), then the kind's own keys.

    Examples
    --------
    >>> core = {k: None for k in CORE if k not in ("kind", "schema")}
    >>> s = summary_of("run", core, final_max_speed=0.0)
    >>> list(s)[:3], list(s)[-1]
    (['kind', 'schema', 'scenario'], 'final_max_speed')
    >>> summary_of("dance", core)
    Traceback (most recent call last):
    ...
    ValueError: a summary is of one of run, mission, swarm, flight, not 'dance'
    """
    if kind not in KINDS:
        raise ValueError(f"a summary is of one of {', '.join(KINDS)}, not {kind!r}")
    missing = [k for k in CORE if k not in ("kind", "schema") and k not in core]
    if missing:
        raise ValueError(f"a {kind} summary lacks {', '.join(missing)}")
    out = {"kind": kind, "schema": SCHEMA}
    out.update((k, core[k]) for k in CORE if k in core)
    clash = [k for k in extra if k in out]
    if clash:
        raise ValueError(f"a {kind} summary's own keys may not redefine {', '.join(clash)}")
    out.update(extra)
    return out


def check_summary(s: dict) -> dict:
    """``s`` if it is a summary of this schema: every core key, the backend of each phase.

    Examples
    --------
    >>> check_summary({"kind": "run"})
    Traceback (most recent call last):
    ...
    ValueError: a run summary lacks schema, scenario, robots, vertices, chains, estimation_strategy, estimation_steps, formation_law, formation_gains, formation_converged_step, final_vertex_error, stable, backend
    """
    missing = [k for k in CORE if k not in s]
    if missing:
        raise ValueError(f"a {s.get('kind', 'result')} summary lacks {', '.join(missing)}")
    if s["kind"] not in KINDS or s["schema"] != SCHEMA:
        raise ValueError(f"not a summary of schema {SCHEMA}: kind {s['kind']!r}, "
                         f"schema {s['schema']!r}")
    b = s["backend"]
    if not (isinstance(b, dict) and set(b) == {"estimation", "formation"}):
        raise ValueError(f"backend must name the executor of each phase, got {b!r}")
    return s
