"""The scenario TOML reference, generated from the pydantic schema.

``python -m polyformation.io.schema_doc > docs/scenario-reference.md`` regenerates the page; a test
checks that the committed page equals what this module produces.

Examples
--------
>>> "| `robots` |" in scenario_reference()
True
"""

from __future__ import annotations

import sys
import typing

from .scenario import (
    CrashConfig,
    EstimationConfig,
    FlightConfig,
    FormationConfig,
    InitialConfig,
    PerturbationsConfig,
    SafetyConfig,
    Scenario,
)

__all__ = ["scenario_reference"]


def _type_name(annotation) -> str:
    """A TOML-flavoured name for a field's type."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Union:
        rest = [a for a in args if a is not type(None)]
        text = " or ".join(_type_name(a) for a in rest)
        return text + (" (optional)" if len(rest) < len(args) else "")
    if origin is typing.Literal:
        return "one of " + ", ".join(f'`{a!r}`'.replace("'", '"') for a in args)
    if origin is list:
        return "list of " + _type_name(args[0])
    if origin is tuple:
        return "[x, y]" if len(args) == 2 else "[" + ", ".join(["number"] * len(args)) + "]"
    return {int: "integer", float: "number", str: "string", bool: "boolean"}.get(
        annotation, getattr(annotation, "__name__", str(annotation)))


def _rows(model, skip=()):
    rows = []
    for name, f in model.model_fields.items():
        if name in skip or f.exclude:
            continue
        if f.is_required():
            default = "required"
        elif f.default_factory is not None:
            default = "table"
        elif f.default is None:
            default = "unset"
        else:
            default = "`" + repr(f.default).replace("'", '"') + "`"
        rows.append(f"| `{name}` | {_type_name(f.annotation)} | {default} | "
                    f"{f.description or ''} |")
    return rows


def scenario_reference() -> str:
    """The Markdown page: one table per TOML table, from the models' fields.

    Examples
    --------
    >>> scenario_reference().splitlines()[0]
    '# Scenario file reference'
    """
    head = "| key | type | default | meaning |\n|---|---|---|---|"
    parts = [
        "# Scenario file reference",
        "",
        "Generated from the pydantic schema by `python -m polyformation.io.schema_doc`; see "
        "[scenarios.md](scenarios.md) for the rules and examples. Unknown keys are errors.",
        "",
        "## Top level",
        "",
        "Exactly one of `r_star`, `polygon`, `shape` and `polygon_file` gives the polygon.",
        "",
        head,
        *_rows(Scenario, skip=("estimation", "formation", "initial", "perturbations",
                               "flight", "safety", "events")),
        "",
    ]
    for title, model in (("[estimation]", EstimationConfig), ("[formation]", FormationConfig),
                         ("[initial]", InitialConfig), ("[perturbations]", PerturbationsConfig),
                         ("[[perturbations.crashes]]", CrashConfig),
                         ("[flight]", FlightConfig), ("[safety]", SafetyConfig)):
        parts += [f"## `{title}`", "", (model.__doc__ or "").strip(), "", head, *_rows(model), ""]
    parts += [
        "## `[[events]]`",
        "",
        "Each event is a table with `step` (formation steps: step 0 is the instant the last "
        "vertex robot finished its first estimate) and exactly one of these keys. Robots that "
        "join get the ids n, n + 1, ... in the order of their events. Impossible events are "
        "refused before the run.",
        "",
        "| key | type | meaning |",
        "|---|---|---|",
        "| `leave` | integer | this robot leaves; its neighbours become neighbours (a vertex "
        "robot hands its role to a non-vertex neighbour) |",
        "| `join` | table `{after = ID, position = [x, y]}` | a new robot joins behind robot "
        "`after` |",
        "| `r_star` | list of [x, y] | a new polygon for the current vertex robots |",
        "| `vertices` | list of integer | new vertex robots in ring order, anchor first (add "
        "`r_star` when their number changes) |",
        "",
    ]
    return "\n".join(parts)


if __name__ == "__main__":  # pragma: no cover
    sys.stdout.write(scenario_reference())
