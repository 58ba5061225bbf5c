"""Editing a scenario's data before it is validated, and reading its files: keys replaced
(``replace_keys``, dotted keys reaching into tables, which ``Scenario.replace`` and the
command line use), a formation law switched with its gains (``with_formation_law``) and a
positions file read (``read_positions``). ``io.scenario`` re-exports them.

Examples
--------
>>> replace_keys({"robots": 7, "formation": {"dt": 0.2}}, {"formation.dt": 0.1})
{'robots': 7, 'formation': {'dt': 0.1}}
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model.shapes import parse_xy_lines, read_text

__all__ = ["read_positions", "with_formation_law", "replace_keys"]


def read_positions(path, rows: int) -> np.ndarray:
    """Read ``rows`` lines of ``x,y`` (blank lines and ``#`` comments ignored).

    Examples
    --------
    >>> import tempfile, os
    >>> with tempfile.NamedTemporaryFile("w", suffix=".csv", delete=False) as f:
    ...     _ = f.write("0,1\\n2.5,-3\\n")
    >>> read_positions(f.name, 2).tolist()
    [[0.0, 1.0], [2.5, -3.0]]
    >>> os.unlink(f.name)
    """
    path = Path(path)
    out = parse_xy_lines(read_text(path, "positions file"), path)
    if len(out) != rows:
        raise InputError(f"{path}: expected {rows} rows of 'x,y', found {len(out)}")
    return out


def with_formation_law(data: dict, law: str) -> dict:
    """A scenario table with ``[formation] law`` set; switching laws drops ``alpha`` and
    ``beta``, since one law's gains do not carry over (the paper's law gets its default, the
    fast law its fastest gains).

    Examples
    --------
    >>> with_formation_law({"formation": {"alpha": 0.3, "dt": 0.2}}, "fast")["formation"]
    {'dt': 0.2, 'law': 'fast'}
    """
    form = dict(data.get("formation") or {})
    if form.get("law", "paper") != law:
        form.pop("alpha", None)
        form.pop("beta", None)
    form["law"] = law
    return {**data, "formation": form}


def replace_keys(data: dict, changes: dict, source: str = "scenario") -> dict:
    """A scenario table with keys replaced (``Scenario.replace``): dotted keys reach into
    tables, a dict merges into the table it names, ``None`` leaves a key alone, a new
    ``robots`` count makes the vertex robots ``auto`` unless given too, and a new formation
    law drops the other law's gains (``with_formation_law``). The input is not changed.

    Examples
    --------
    >>> replace_keys({"robots": 7, "vertices": [0, 2, 4], "formation": {"dt": 0.2}},
    ...              {"formation.max_steps": 9, "robots": 8})
    {'robots': 8, 'vertices': 'auto', 'formation': {'dt': 0.2, 'max_steps': 9}}
    """
    out = copy.deepcopy(data)
    flat = {}
    for key, value in changes.items():
        if isinstance(value, dict):
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    for key, value in sorted(flat.items(), key=lambda kv: kv[0] != "formation.law"):
        if value is None:
            continue
        *tables, last = key.split(".")
        target = out
        for name in tables:
            target = target.setdefault(name, {})
            if not isinstance(target, dict):
                raise InputError(f"{source}: {key}: {name} is not a table")
        if key == "formation.law":
            out.update(with_formation_law(out, value))
        else:
            target[last] = value
    if flat.get("robots") is not None and flat.get("vertices") is None:
        out["vertices"] = "auto"
    return out
