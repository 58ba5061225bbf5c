"""Parameter sweeps: a grid of runs, one row each, on Dask, resumable.

A sweep spec (TOML)::

    kind = "estimate"            # "estimate": one chain (Section III); "run": whole scenarios
    base = "hexagon-120"         # kind = "run": built-in name or scenario file (relative path)

    [grid]                       # every combination of these lists is one run
    robots = [5, 10, 20]
    strategy = ["latest", "two-instant"]
    alpha = [0.5]
    dt = [0.01]
    seed = { start = 0, count = 1000 }   # a range, or a list

For ``kind = "run"`` the grid keys are scenario keys, dotted for tables
(``"formation.sigma" = [1, 2]``, ``"initial.seed" = {start = 0, count = 10}``, ``robots``...).

Each finished run is appended to the output CSV at once (one line, flushed and synced); a run
is keyed by its parameters (``run_id``), so starting the same sweep again with the same
``--out`` skips the finished runs and loses none.

Examples
--------
>>> spec = parse_spec({"kind": "estimate", "grid": {"robots": [4, 6], "seed": [0, 1]}})
>>> [p["robots"] for p in spec.points()]
[4, 4, 6, 6]
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import logging
import math
import os
import signal
import sys
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import defaults
from ..errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["SweepSpec", "parse_spec", "load_spec", "run_point", "run_task", "tasks", "run_sweep",
           "read_rows", "run_id"]

KINDS = ("estimate", "run")
ESTIMATE_KEYS = {"robots", "strategy", "alpha", "dt", "seed", "spread", "max_steps"}


@dataclass
class SweepSpec:
    """A validated sweep: its kind, base scenario (for ``run``) and grid."""

    kind: str
    base: object
    grid: dict
    skip_estimation: bool = False

    def points(self) -> list[dict]:
        """Every combination of the grid, in a fixed order."""
        keys = list(self.grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k]
                                                                         for k in keys))]


def _values(key: str, value, source: str) -> list:
    if isinstance(value, dict):
        if set(value) != {"start", "count"}:
            raise InputError(f"{source}: grid.{key}: a range is {{start = A, count = N}}")
        start, count = value["start"], value["count"]
        if not (isinstance(start, int) and isinstance(count, int) and count > 0):
            raise InputError(f"{source}: grid.{key}: start and count must be integers, "
                             "count > 0")
        return list(range(start, start + count))
    if isinstance(value, list):
        if not value:
            raise InputError(f"{source}: grid.{key} is empty")
        return value
    return [value]


def parse_spec(data: dict, source: str = "sweep", base_dir=None) -> SweepSpec:
    """Validate a sweep spec given as a dictionary.

    Examples
    --------
    >>> parse_spec({"kind": "run", "base": "triangle-7",
    ...             "grid": {"formation.sigma": [1, 2]}}).points()
    [{'formation.sigma': 1}, {'formation.sigma': 2}]
    """
    from ..io.scenario import scenario_data

    unknown = set(data) - {"kind", "base", "grid", "skip_estimation"}
    if unknown:
        raise InputError(f"{source}: unknown key '{sorted(unknown)[0]}'")
    kind = data.get("kind", "run")
    if kind not in KINDS:
        raise InputError(f"{source}: kind must be one of {', '.join(KINDS)}, got '{kind}'")
    grid_in = data.get("grid")
    if not isinstance(grid_in, dict) or not grid_in:
        raise InputError(f"{source}: a [grid] table with at least one key is needed")
    grid = {k: _values(k, v, source) for k, v in grid_in.items()}
    base = None
    if kind == "estimate":
        bad = set(grid) - ESTIMATE_KEYS
        if bad:
            raise InputError(f"{source}: grid.{sorted(bad)[0]} is not a parameter of an "
                             f"estimate run ({', '.join(sorted(ESTIMATE_KEYS))})")
        if "robots" not in grid:
            raise InputError(f"{source}: an estimate sweep needs grid.robots")
    else:
        if "base" not in data:
            raise InputError(f"{source}: a run sweep needs base (a built-in or scenario file)")
        name = str(data["base"])
        if base_dir is not None and not Path(name).is_absolute() and \
                (Path(base_dir) / name).exists():
            name = str(Path(base_dir) / name)
        base = scenario_data(name)
    spec = SweepSpec(kind=kind, base=base, grid=grid,
                     skip_estimation=bool(data.get("skip_estimation", False)))
    # validate every point now, so a bad value fails before any worker starts
    for point in spec.points():
        _check_point(spec, point, source)
    return spec


def load_spec(path) -> SweepSpec:
    """Read and validate a sweep spec file.

    Examples
    --------
    >>> import tempfile, os
    >>> with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
    ...     _ = f.write('kind = "estimate"\\n[grid]\\nrobots = [5]\\n')
    >>> len(load_spec(f.name).points())
    1
    >>> os.unlink(f.name)
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise InputError(f"sweep spec not found: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: invalid TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read sweep spec {path}: {e}") from None
    return parse_spec(data, source=str(path), base_dir=path.parent)


def _scenario_for(spec: SweepSpec, point: dict, source: str = "sweep"):
    from ..io.scenario import replace_keys, scenario_from_dict

    data, src, base_dir = spec.base
    data = replace_keys(data, point, source=f"{source}: grid")
    return scenario_from_dict(data, source=f"{source} point {point}", base_dir=base_dir)


def _check_point(spec: SweepSpec, point: dict, source: str) -> None:
    if spec.kind == "run":
        _scenario_for(spec, point, source)
        return
    p = _estimate_params(point)
    from ..model.estimators import STRATEGY_SIGMA

    if not (isinstance(p["robots"], int) and p["robots"] >= 2):
        raise InputError(f"{source}: robots must be an integer >= 2, got {p['robots']!r}")
    if p["strategy"] not in STRATEGY_SIGMA:
        raise InputError(f"{source}: unknown strategy '{p['strategy']}'")
    for key in ("alpha", "dt", "spread"):
        v = p[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v <= 0:
            raise InputError(f"{source}: {key} must be a finite number > 0, got {v!r}")


def _estimate_params(point: dict) -> dict:
    p = {"strategy": defaults.ESTIMATION_STRATEGY, "alpha": defaults.ESTIMATION_ALPHA,
         "dt": defaults.ESTIMATION_DT, "seed": defaults.INITIAL_SEED,
         "spread": defaults.INITIAL_SPREAD, "max_steps": defaults.ESTIMATION_MAX_STEPS}
    p.update(point)
    return p


def run_id(point: dict) -> str:
    """A stable key for a point of the grid.

    Examples
    --------
    >>> run_id({"a": 1, "b": 2}) == run_id({"b": 2, "a": 1})
    True
    """
    text = json.dumps(point, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def run_point(spec: SweepSpec, point: dict) -> dict:
    """Run one point and return its row (parameters, then results).

    Examples
    --------
    >>> spec = parse_spec({"kind": "estimate", "grid": {"robots": [6]}})
    >>> run_point(spec, spec.points()[0])["estimate"]
    6
    """
    row = {"run_id": run_id(point)}
    if spec.kind == "estimate":
        params = _estimate_params(point)
        row.update(params)
        row.update(_run_estimate(params))
        return row
    row.update(point)
    from ..sim.simulation import run_scenario

    res = run_scenario(_scenario_for(spec, point), skip_estimation=spec.skip_estimation,
                       force=False, record_every=10**9)
    summ = res.summary()
    chains = summ.pop("chains")
    summ["estimates"] = json.dumps([c["estimate"] for c in chains])
    summ["chain_robots"] = json.dumps([c["robots"] for c in chains])
    summ["correct"] = all(c["estimate"] in (None, c["robots"]) for c in chains)
    summ["vertices"] = json.dumps(summ["vertices"])
    row.update(summ)
    return row


def run_task(spec: SweepSpec, points: list) -> list[dict]:
    """Run a group of points; an estimate group differs only by seed and runs as one batch.

    Examples
    --------
    >>> spec = parse_spec({"kind": "estimate", "grid": {"robots": [5], "seed": [0, 1]}})
    >>> [r["estimate"] for r in run_task(spec, spec.points())]
    [5, 5]
    """
    if spec.kind != "estimate" or len(points) == 1:
        return [run_point(spec, p) for p in points]
    params = [_estimate_params(p) for p in points]
    results = _run_estimate_batch(params)
    rows = []
    for p, prm, res in zip(points, params, results):
        row = {"run_id": run_id(p)}
        row.update(prm)
        row.update(res)
        rows.append(row)
    return rows


def tasks(spec: SweepSpec, points: list, batch: int = 200) -> list[list[dict]]:
    """Group points into tasks: estimate points that differ only by seed, ``batch`` at a time.

    Examples
    --------
    >>> spec = parse_spec({"kind": "estimate", "grid": {"robots": [5, 6], "seed": [0, 1, 2]}})
    >>> [len(t) for t in tasks(spec, spec.points(), batch=2)]
    [2, 1, 2, 1]
    """
    if spec.kind != "estimate":
        return [[p] for p in points]
    groups: dict = {}
    for p in points:
        key = json.dumps({k: v for k, v in p.items() if k != "seed"}, sort_keys=True)
        groups.setdefault(key, []).append(p)
    out = []
    for g in groups.values():
        out.extend(g[i:i + batch] for i in range(0, len(g), batch))
    return out


def _run_estimate(p: dict) -> dict:
    return _run_estimate_batch([p])[0]


def _run_estimate_batch(ps: list) -> list[dict]:
    """Runs that differ only by seed, as one batch (same per-run results as one by one)."""
    from ..model.estimators import EVENT_STRATEGIES, strategy_sigma
    from ..model.ring import Ring
    from ..model.stability import estimation_spectral_radius
    from ..sim.engine import run_estimation

    p = ps[0]
    n = int(p["robots"])
    ring = Ring.single_chain(n)
    q0 = Ring.single_chain_positions(np.stack([
        np.random.default_rng(int(pb["seed"])).uniform(-pb["spread"], pb["spread"], (n - 1, 2))
        for pb in ps]))
    rho = (None if p["strategy"] in EVENT_STRATEGIES else  # nothing to be unstable
           estimation_spectral_radius(n - 1, p["alpha"] * p["dt"], strategy_sigma(p["strategy"])))
    if rho is not None and not rho < 1.0:
        return [{"estimate": None, "stopped_step": None, "settled_step": None,
                 "correct": False, "stopped_time": None, "settled_time": None,
                 "spectral_radius": rho, "stable": False} for _ in ps]
    est = run_estimation(ring, q0, strategy=p["strategy"], alpha=p["alpha"], dt=p["dt"],
                         max_steps=int(p["max_steps"]), record_every=None, history=False,
                         truth=[n, 1], settle_until_stop=True, engine="auto")
    out = []
    for b in range(len(ps)):
        stopped, settled = int(est.stopped_step[b, 0]), int(est.settled[b, 0])
        out.append({"estimate": int(est.estimate[b, 0]),
                    "stopped_step": stopped if stopped >= 0 else None,
                    "settled_step": settled if settled >= 0 else None,
                    "correct": bool(est.estimate[b, 0] == n),
                    "stopped_time": stopped * p["dt"] if stopped >= 0 else None,
                    "settled_time": settled * p["dt"] if settled >= 0 else None,
                    "spectral_radius": rho, "stable": True})
    return out


ESTIMATE_RESULTS = ["estimate", "stopped_step", "settled_step", "correct", "stopped_time",
                    "settled_time", "spectral_radius", "stable"]
RUN_RESULTS = ["scenario", "robots", "vertices", "estimation_strategy", "estimation_steps",
               "estimation_complete", "formation_sigma", "formation_steps",
               "formation_converged_step", "formation_converged_time", "final_vertex_error",
               "final_max_speed", "stable", "estimates", "chain_robots", "correct"]
ESTIMATE_PARAMS = ["robots", "strategy", "alpha", "dt", "seed", "spread", "max_steps"]


def _columns(spec: SweepSpec) -> list[str]:
    if spec.kind == "estimate":
        return ["run_id"] + ESTIMATE_PARAMS + ESTIMATE_RESULTS
    grid = [k for k in spec.grid if k not in RUN_RESULTS]
    return ["run_id"] + grid + RUN_RESULTS


def read_rows(path) -> list[dict]:
    """The complete rows of a sweep's CSV (a torn last line from a crash is ignored).

    Examples
    --------
    >>> read_rows("/nonexistent.csv")
    []
    """
    path = Path(path)
    if not path.exists():
        return []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read the sweep results {path}: {e}") from None
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]  # torn write
    rows = list(csv.DictReader(io.StringIO("".join(lines))))
    if not rows:
        return []
    width = len(rows[0])
    return [r for r in rows if len(r) == width and None not in r.values()]


def _repair(path: Path) -> None:
    """Cut a torn last line so that appends start on a fresh line."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with path.open("r+b") as f:
            f.truncate(cut)


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _on_dask(spec, groups, write, scheduler, workers) -> None:
    """Run the task groups on a Dask cluster (an embedded local one, or ``scheduler``), writing
    each group's rows as it finishes."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("sweeps run on Dask: pip install 'polyformation[sweep]' "
                         "(or use --serial)") from None
    cluster = client = None
    futures: list = []
    try:
        if scheduler is None:
            with _quiet_workers(), warnings.catch_warnings():
                # its HTTP server (health checks) takes another port when 8787 is taken
                warnings.filterwarnings("ignore", message="Port .* is already in use")
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                       threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise InputError(f"cannot reach the Dask scheduler at {scheduler}: "
                                 f"{e}") from None
        futures = [client.submit(run_task, spec, g, pure=False) for g in groups]
        for fut in as_completed(futures):
            write(fut.result())
    except BaseException:
        # interrupted or failed: what is written stays (each finished run a whole, synced
        # line, so the same command resumes); the cluster goes without a word
        _close_quietly(client, cluster, futures)
        raise
    client.close()
    if cluster is not None:
        cluster.close()


@contextmanager
def _quiet_workers():
    """Start worker processes with Ctrl-C ignored (an ignored signal stays ignored in a
    child, and Python then leaves it so): a terminal's Ctrl-C reaches the whole process
    group, and only this process should act on it, by closing the cluster. A Ctrl-C pressed
    in the seconds the cluster takes to start is ignored (an interrupt in the middle of its
    start would leave its threads waiting for it forever). The workers log nothing short of
    critical: not their tasks cancelled when the cluster closes early, nor a heartbeat that
    finds the scheduler gone (a task's own error reaches this process with its result)."""
    env = os.environ.get("DASK_LOGGING__DISTRIBUTED")
    os.environ["DASK_LOGGING__DISTRIBUTED"] = "critical"
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: leave the signal as it is
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
        if env is None:
            os.environ.pop("DASK_LOGGING__DISTRIBUTED", None)
        else:
            os.environ["DASK_LOGGING__DISTRIBUTED"] = env


def _close_quietly(client, cluster, futures) -> None:
    """Cancel what is left and close the client and the cluster, with Dask's and asyncio's
    log of the shutdown (workers killed, tasks cancelled) kept off the terminal."""
    loggers = [logging.getLogger(n) for n in ("distributed", "asyncio", "tornado")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        with contextlib.suppress(Exception):
            if client is not None and futures:
                client.cancel(futures)
        with contextlib.suppress(Exception):
            if client is not None:
                client.close(timeout=5)
        with contextlib.suppress(Exception):
            if cluster is not None:
                cluster.close(timeout=5)
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def run_sweep(spec: SweepSpec, out, scheduler: str | None = None, workers: int | None = None,
              serial: bool = False, progress=None) -> dict:
    """Run every point not already in ``out`` (CSV), appending one line per finished run.

    Parameters
    ----------
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``); default: an embedded
        ``LocalCluster`` with one worker process per core.
    serial : bool
        Run in this process, without Dask (a reference for tests).

    Returns
    -------
    dict
        ``{"total", "skipped", "ran", "out"}``.

    Examples
    --------
    >>> import tempfile, os
    >>> spec = parse_spec({"kind": "estimate", "grid": {"robots": [3, 4]}})
    >>> out = os.path.join(tempfile.mkdtemp(), "s.csv")
    >>> run_sweep(spec, out, serial=True)["ran"]
    2
    >>> run_sweep(spec, out, serial=True)["skipped"]
    2
    """
    out = Path(out)
    points = spec.points()
    done = {r["run_id"] for r in read_rows(out)}
    todo = [p for p in points if run_id(p) not in done]
    info = {"total": len(points), "skipped": len(points) - len(todo), "ran": 0, "out": str(out)}
    if not todo:
        return info
    _repair(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    new_file = not out.exists() or out.stat().st_size == 0
    columns = _columns(spec) if new_file else next(csv.reader(out.open()))

    with out.open("a", newline="") as f:
        writer = csv.writer(f)
        if new_file:
            writer.writerow(columns)
            f.flush()

        def write(rows):
            for row in rows:
                writer.writerow([_fmt(row.get(c)) for c in columns])
            f.flush()
            os.fsync(f.fileno())
            info["ran"] += len(rows)
            if progress:
                progress(len(rows))

        groups = tasks(spec, todo)
        if serial:
            for g in groups:
                write(run_task(spec, g))
            return info
        _on_dask(spec, groups, write, scheduler, workers)
    return info
