"""The commands of the studies and the files: ``reproduce``, ``robustness``, ``compare``,
``animate``, ``view``, ``bench``, ``sweep`` and ``version``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from .._version import __version__
from ..errors import InputError
from ..model.registry import notice
from ..io.files import check_writable, check_writable_file
from .common import (SAFETY_RADIUS, SENSING_RADIUS, _emit_json, _load_any_scenario,
                     _load_or_run, _progress, _safety_changes, app)
from .printing import bench_table


@app.command()
def reproduce(
    out: Path = typer.Option(Path("reproduction"), help="folder for report.md, report.html, "
                             "claims.json and the figures"),
    quick: bool = typer.Option(False, help="smaller grids and fewer runs (about 30 s)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    json_out: bool = typer.Option(False, "--json", help="print claims.json's object"),
) -> None:
    """Regenerate Section V of the paper and check every claim: report.md, report.html,
    claims.json."""
    from ..studies.reproduce import build_report, work_units, write_reproduction

    check_writable(out)
    with _progress(not quiet, "reproducing Section V", total=work_units(quick),
                   unit="parts") as prog:
        rep = build_report(quick=quick, progress=prog)
    write_reproduction(rep, out)
    if json_out:
        _emit_json(rep.claims_json())
        return
    verdicts = [c.verdict for c in rep.claims]
    print(f"{len(rep.claims)} claims checked: {verdicts.count('agree')} agree, "
          f"{verdicts.count('partly')} partly, {verdicts.count('differ')} differ "
          f"({rep.facts['elapsed_s']:.0f} s)")
    for c in rep.claims:
        print(f"  {c.verdict:<7} {c.source}: {c.claim}")
    print(f"wrote {out / 'report.md'}, {out / 'report.html'}, {out / 'claims.json'} and "
          f"{len(rep.figures)} figures")


@app.command()
def robustness(
    out: Path = typer.Option(Path("robustness"), help="folder for robustness.md, .html, "
                             ".json and the figures"),
    runs: int = typer.Option(200, help="Monte Carlo runs per point"),
    quick: bool = typer.Option(False, help="small grids and a 7-robot join/leave (about a "
                               "minute with --runs 20)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    json_out: bool = typer.Option(False, "--json", help="print the tolerated limits as JSON"),
) -> None:
    """Measure what holds under noise, loss, delay, leaving and joining: Monte Carlo report."""
    from ..studies.robustness import (TOLERANCE_HEADERS, build_study, tolerance_rows,
                                     work_units, write_robustness)
    from ..viz.report import text_table

    if not 1 <= runs <= 100_000:
        raise InputError(f"--runs must be in 1..100000, got {runs}")
    check_writable(out)
    with _progress(not quiet, "robustness study", total=work_units(quick),
                   unit="points") as prog:
        study = build_study(quick=quick, runs=runs, progress=prog)
    written = write_robustness(study, out)
    if json_out:
        _emit_json({"tolerates": study["tolerates"], "runs": runs,
                    "recovery": study["join_leave"].recovery()})
        return
    if study["tolerates"]:
        print(text_table(TOLERANCE_HEADERS, tolerance_rows(study["tolerates"])))
    recovery = study["join_leave"].recovery()
    if recovery:
        print()
        print(text_table([f"{study['join_leave'].name}: event", "recovered after [s]"],
                         [[r["event"], "never" if r["recovery_time"] is None
                           else round(r["recovery_time"], 1)] for r in recovery]))
    print(f"wrote {len(written)} files to {out} ({study['elapsed_s']:.0f} s)")


@app.command()
def compare(
    scenario: str = typer.Argument("hexagon-120", help="TOML file or built-in name"),
    max_speed: float = typer.Option(1.0, "--max-speed", help="speed limit for every law [m/s]"),
    skip_estimation: bool = typer.Option(False, help="give the vertex robots the true counts"),
    safety_radius: Optional[float] = SAFETY_RADIUS,
    sensing_radius: Optional[float] = SENSING_RADIUS,
    out: Optional[Path] = typer.Option(None, help="write compare.json, compare.md and "
                                       "compare.png here"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Formation laws side by side: displacement-based consensus (the textbook baseline), the
    paper's law and the fast law, under one speed limit."""
    from ..studies.compare import compare as run_compare
    from ..studies.compare import public, write_compare

    if out is not None:
        check_writable(out)
    from ..studies.compare import laws_compared

    with _progress(not quiet, "comparing the formation laws", total=len(laws_compared()),
                   unit="laws") as prog:
        res = run_compare(_load_any_scenario(scenario), max_speed=max_speed,
                          skip_estimation=skip_estimation, progress=prog,
                          safety=_safety_changes(safety_radius, sensing_radius))
    written = write_compare(res, out) if out is not None else []
    if json_out:
        _emit_json(public(res))
        return
    b = res["bound_time_s"]
    print(f"{res['scenario']}: {res['robots']} robots, speed limit {max_speed:g} m/s, "
          f"travel-time bound {b:.1f} s")
    if res["safety"]:
        near = ", ".join(f"{r['law']} {r['closest_m']:.3g} m"
                         + ("" if r["filtered"] else " (no filter)") for r in res["rows"])
        print(f"safety filter: radius {res['safety']['radius']:g} m; closest pair: {near}")
    print(f"{'law':>10} {'local':>6} {'steps':>7} {'time s':>8} {'x bound':>8} "
          f"{'excursion m':>12} {'final error':>12}")
    for r in res["rows"]:
        t = r["converged_time_s"]
        print(f"{r['law']:>10} {'yes' if r['local'] else 'no':>6} "
              f"{'-' if t is None else r['converged_step']:>7} "
              f"{'-' if t is None else f'{t:.1f}':>8} {'-' if t is None else f'{t / b:.2f}':>8} "
              f"{r['peak_excursion_m']:>12.2f} {r['final_vertex_error']:>12.2e}")
    if written:
        print(f"wrote {len(written)} files to {out}")


@app.command()
def animate(
    source: str = typer.Argument(..., help="run folder (from run --out) or scenario"),
    out: Path = typer.Option(..., help="FILE.gif or FILE.mp4"),
    fps: int = typer.Option(15, help="frames per second"),
    duration: float = typer.Option(10.0, help="length of the animation [s]; frames are "
                                   "sampled evenly in time"),
    size: int = typer.Option(520, help="frame width and height [px]"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
) -> None:
    """Animate a run: ring edges, vertex robots, target outline, time and phase."""
    from ..viz.animate import write_animation

    if not 100 <= size <= 2000:
        raise InputError(f"--size must be in 100..2000, got {size}")
    check_writable_file(out)
    result = _load_or_run(source, quiet)
    frames = max(2, round(fps * duration))
    with _progress(not quiet, f"rendering {out.name}", total=frames, unit="frames") as prog:
        path = write_animation(result, out, fps=fps, duration=duration, size_px=size,
                               progress=prog)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {frames} frames)")


@app.command()
def view(
    source: Optional[str] = typer.Argument(None, help="run folder (from run --out) or "
                                           "scenario"),
    out: Optional[Path] = typer.Option(None, help="HTML file (default: RUN_DIR/view.html; "
                                       "with --live: ./live-view.html)"),
    max_frames: int = typer.Option(600, help="frames kept, evenly in time"),
    live: Optional[str] = typer.Option(None, help="HOST:PORT (or PORT) of a running system "
                                       "served with --live: the page plays it as it goes"),
    open_page: bool = typer.Option(False, "--open", help="open the page in the web browser"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
) -> None:
    """Write one self-contained HTML page that plays a run (no network needed), or, with
    --live, one that plays a running system (`polyform run/swarm/fly/robot --live`) as it
    goes."""
    from ..io.files import atomic_write_bytes
    from ..viz.view import live_viewer_html, viewer_html

    if (source is None) == (live is None):
        raise InputError("give a run folder or scenario, or --live HOST:PORT (one of them)")
    if max_frames < 2:
        raise InputError(f"--max-frames must be >= 2, got {max_frames}")
    if out is not None:
        check_writable_file(out)
    if live is not None:
        from ..viz.live import parse_endpoint

        host, port = parse_endpoint(live)
        url = f"ws://{host}:{port}"
        path = atomic_write_bytes(out or Path("live-view.html"),
                                  live_viewer_html(url, f"live: {url}").encode())
        print(f"wrote {path}: it plays {url} as it goes; open it in a browser")
    else:
        result = _load_or_run(source, quiet)
        if out is None:
            out = (Path(source) if Path(source).is_dir() else Path(".")) / "view.html"
        path = atomic_write_bytes(out, viewer_html(result, max_frames).encode())
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB); open it in a browser")
    if open_page:
        import webbrowser

        webbrowser.open(path.resolve().as_uri())


@app.command()
def export(
    source: Path = typer.Argument(..., help="run folder (from run --out)"),
    fmt: str = typer.Option(..., "--format", help="mcap (Foxglove's messages, the live "
                               "extra) or rosbag2 (a ROS 2 bag, the ros2 extra)"),
    out: Optional[Path] = typer.Option(None, help="file (mcap) or new folder (rosbag2); "
                                       "default RUN_DIR/run.mcap or RUN_DIR/rosbag2"),
    storage: str = typer.Option("mcap", help="rosbag2 storage: mcap or sqlite3"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
) -> None:
    """Convert a run folder to MCAP or a ROS 2 bag (docs/live.md)."""
    from ..sim.simulation import load_run
    from ..viz.record import check_recording, write_mcap, write_rosbag2

    if fmt not in ("mcap", "rosbag2"):
        raise InputError(f"--format must be mcap or rosbag2, got {fmt!r}")
    if not source.is_dir():
        raise InputError(f"{source} is not a run folder (write one with `polyform run "
                         "SCENARIO --out DIR`)")
    target = out or source / ("run.mcap" if fmt == "mcap" else "rosbag2")
    if fmt == "mcap":
        check_recording(target)
    elif target.exists():
        raise InputError(f"{target} exists: a rosbag2 recording is a new folder (--out)")
    result = load_run(source)
    with _progress(not quiet, f"writing {target.name}", total=None):
        path = (write_mcap(result, target) if fmt == "mcap"
                else write_rosbag2(result, target, storage))
    print(f"wrote {path}")


@app.command()
def bench(
    robots: Optional[list[int]] = typer.Option(None, "--robots", "-n", help="ring sizes "
                                               "(repeat the option); default 1e3, 1e5, 1e6"),
    batch: Optional[int] = typer.Option(None, "--batch", "-b", help="rings of 120 robots in "
                                        "the batch rows (default 1000; with --mission 200)"),
    mission: bool = typer.Option(False, "--mission", help="time the mission engine (noise "
                                 "and loss) on its NumPy and fused backends instead"),
    quick: bool = typer.Option(False, help="fewer steps and no 1e6 case"),
    backend: Optional[list[str]] = typer.Option(None, help="fused | numpy | python (repeat); "
                                                "with --mission: mission-fused | "
                                                "mission-numpy"),
    engine: Optional[list[str]] = typer.Option(None, hidden=True,
                                               help="the former name of --backend"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress display"),
    json_out: bool = typer.Option(False, "--json", help="print a JSON list of rows"),
) -> None:
    """Robot-steps per second and peak memory of each backend, measured in one run."""
    from ..sim import fused
    from ..studies.bench import default_cases, measure_all, mission_cases, runs_made

    if engine:
        if backend:
            raise InputError("give --backend (--engine is its former name), not both")
        notice("bench --engine is now called --backend")
        backend = engine
    engine = backend
    if batch is not None and not 1 <= batch <= 100_000:
        raise InputError(f"--batch must be in 1..100000, got {batch}")
    known = ("mission-fused", "mission-numpy") if mission else ("fused", "numpy", "python")
    engines = tuple(engine) if engine else known
    for e in engines:
        if e not in known:
            raise InputError(f"unknown backend '{e}' (choose from {', '.join(known)})")
    fused_name = "mission-fused" if mission else "fused"
    if fused_name in engines and not fused.available():
        if engine:
            raise InputError("the fused backend needs numba: pip install "
                             "'polyformation[compiled]'")
        engines = tuple(e for e in engines if e != fused_name)
    if mission:
        if robots:
            raise InputError("--mission times rings of 120 robots; leave out --robots")
        cases = mission_cases(quick=quick, batch=batch, engines=engines)
    else:
        for n in robots or []:
            if n < 12:
                raise InputError(f"--robots must be >= 12, got {n}")
        cases = default_cases(quick=quick, robots=robots, engines=engines, batch=batch)
    with _progress(not quiet, "benchmarking", total=runs_made(cases),
                   unit="runs") as prog:
        rows = measure_all(cases, repeats=3, progress=prog)
    if json_out:
        sys.stdout.write(json.dumps(rows) + "\n")
        return
    print(bench_table(rows))


@app.command()
def sweep(
    spec: Path = typer.Argument(..., help="sweep spec (TOML)"),
    out: Path = typer.Option(..., help="results: FILE.csv (or FILE.parquet with pyarrow)"),
    scheduler: Optional[str] = typer.Option(None, help="existing Dask scheduler, "
                                            "tcp://HOST:PORT (default: a local cluster)"),
    workers: Optional[int] = typer.Option(None, help="local cluster workers (default: cores)"),
    serial: bool = typer.Option(False, help="run in this process, without Dask"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    json_out: bool = typer.Option(False, "--json", help="print a JSON summary"),
) -> None:
    """Run a grid of runs on Dask, one row per run; resumable with the same --out."""
    from ..studies.sweep import load_spec, read_rows, run_sweep

    sp = load_spec(spec)
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if not str(out) or out.is_dir() or out.suffix.lower() not in (".csv", ".parquet"):
        raise InputError(f"--out must be a file ending in .csv or .parquet, got '{out}'")
    check_writable_file(out)
    parquet = out.suffix.lower() == ".parquet"
    if parquet:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise InputError("Parquet output needs pyarrow (pip install pyarrow), or write "
                             "a .csv") from None
    journal = out.with_suffix(".csv") if parquet else out
    total = len(sp.points())
    with _progress(not quiet, "sweep", total=total,
                   completed=len(read_rows(journal)), unit="runs") as prog:
        info = run_sweep(sp, journal, scheduler=scheduler, workers=workers, serial=serial,
                         progress=prog)
    if parquet:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        from ..io.files import atomic_target

        with atomic_target(out) as tmp:
            pq.write_table(pacsv.read_csv(str(journal)), str(tmp))
        info["out"] = str(out)
    if json_out:
        _emit_json(info)
        return
    print(f"{info['total']} runs: {info['ran']} ran now, {info['skipped']} already in "
          f"{journal}; results in {info['out']}")


@app.command()
def variants(
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """List the registered variants: formation laws, counting strategies, backends and bodies
    (with those that plugins named in $POLYFORMATION_PLUGINS add)."""
    from ..model.estimators import STRATEGIES
    from ..model.formation_laws import FORMATION_LAWS
    from ..runtime.flight import BODIES
    from ..runtime.transport import TRANSPORTS
    from ..sim.simulation import BACKENDS

    kinds = {"formation laws": FORMATION_LAWS, "counting strategies": STRATEGIES,
             "backends": BACKENDS, "bodies": BODIES, "transports": TRANSPORTS}
    table = {kind: [{"name": v.name, "about": v.about, "params": list(v.params),
                     "former_names": list(v.aliases)} for v in reg]
             for kind, reg in kinds.items()}
    if json_out:
        _emit_json(table)
        return
    for kind, rows in table.items():
        print(f"{kind}:")
        for r in rows:
            former = f" (formerly {', '.join(r['former_names'])})" if r["former_names"] else ""
            print(f"  {r['name']:<24} {r['about']}{former}")


@app.command()
def version() -> None:
    """Print the version."""
    print(__version__)
