"""The polyform CLI: JSON contract, files written, and one-line errors with exit code 2."""

import json
import re
import subprocess
import sys

import pytest

from polyformation.cli import main


def call(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def call_json(capsys, *args):
    rc, out, err = call(capsys, *args, "--json")
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


def assert_one_line_error(rc, out, err, *fragments):
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for f in fragments:
        assert f in lines[0], lines[0]


def test_estimate_json_contract(capsys):
    d = call_json(capsys, "estimate", "--robots", 20)
    types = {"robots": int, "strategy": str, "declared": bool, "declared_estimate": int,
             "declared_step": int, "declared_right": bool, "last_estimate": int,
             "last_estimate_right": bool, "settled_step": int, "ratio": float,
             "spectral_radius": float, "stable": bool}
    for key, typ in types.items():
        assert isinstance(d[key], typ), key
    assert d["robots"] == 20 and d["declared_estimate"] == 20 and d["stable"]
    assert d["declared"] and d["declared_right"] and d["last_estimate_right"]
    assert 0 <= d["settled_step"] <= d["declared_step"]
    # no key that reads as a count declared when none was
    assert not {"estimate", "stopped_step", "correct"} & set(d)


def test_estimate_keys_say_whether_a_count_was_declared_and_whether_it_is_right(capsys):
    d = call_json(capsys, "estimate", "-n", 20, "--strategy", "two-instant-as-printed",
                  "--max-steps", 3000)
    assert d["declared"] is False and d["declared_estimate"] is None
    assert d["declared_step"] is None and d["declared_right"] is None
    assert d["last_estimate"] == 18 and d["last_estimate_right"] is False
    rc, out, _ = call(capsys, "estimate", "-n", 20, "--strategy", "two-instant-as-printed",
                      "--max-steps", 3000)
    assert "none declared" in out and "rounds to 18" in out and "wrong" in out
    # perturbed: the mission engine's count, the same keys
    d = call_json(capsys, "estimate", "-n", 6, "--delay", "2", "--max-steps", 20000)
    assert d["declared"] and d["declared_estimate"] == 6 and d["declared_right"]
    assert d["last_estimate"] == 6 and d["perturbations"]["delay"] == 2


def test_progress_goes_to_stderr_with_a_total_and_the_time_left(capsys, monkeypatch):
    import polyformation.cli.common as cli

    monkeypatch.setattr(cli, "PROGRESS_EVERY_S", 0.0)  # a line at every report
    d = call_json(capsys, "run", "triangle-7")  # stdout: exactly one JSON object
    assert d["robots"] == 7
    rc = main(["run", "triangle-7", "--json"])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 0 and json.loads(out) and lines
    assert all(line.startswith("polyform: running triangle-7: ") for line in lines)
    assert all(" steps (" in line and " so far" in line for line in lines)
    assert any(line.endswith(" left") for line in lines)
    # once the estimation ends, the total is exact: the last line's total is the run's
    s = d
    total = s["estimation_steps"] + s["formation_steps"]
    assert f"/{total:,} steps" in lines[-1]
    rc = main(["run", "triangle-7", "--json", "--quiet"])
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("strategy", ["latest", "two-instant"])
def test_estimate_strategies_and_seeds(capsys, strategy):
    for seed in (0, 1):
        d = call_json(capsys, "estimate", "-n", 9, "--strategy", strategy, "--seed", seed)
        assert d["declared_estimate"] == 9 and d["strategy"] == strategy


def test_estimate_printed_strategy_is_biased(capsys):
    d = call_json(capsys, "estimate", "-n", 20, "--strategy", "two-instant-as-printed",
                  "--max-steps", 8000)
    assert d["last_estimate"] == 18 and d["declared_step"] is None
    assert abs(d["last_estimate_value"] - 18.2688) < 1e-3


def test_estimate_init_file(tmp_path, capsys):
    f = tmp_path / "init.txt"
    f.write_text("\n".join(f"{i},{-i * 0.5}" for i in range(1, 7)) + "\n")
    d = call_json(capsys, "estimate", "-n", 7, "--init", f)
    assert d["declared_estimate"] == 7
    f.write_text("1,2\n3,4\n")
    assert_one_line_error(*call(capsys, "estimate", "-n", 7, "--init", f), "expected 6 rows")
    f.write_text("\n".join(["1,2"] * 5 + ["1,abc"]) + "\n")
    assert_one_line_error(*call(capsys, "estimate", "-n", 7, "--init", f), "not a number")


def test_estimate_unstable_refused_then_forced(capsys):
    rc, out, err = call(capsys, "estimate", "-n", 40, "--strategy", "two-instant")
    assert_one_line_error(rc, out, err, "unstable", "alpha*dt < 0.00308267", "--force")
    d = call_json(capsys, "estimate", "-n", 40, "--strategy", "two-instant", "--force",
                  "--max-steps", 3000)
    assert d["stable"] is False and d["spectral_radius"] > 1


def test_stability_json_contract(capsys):
    d = call_json(capsys, "stability", "--robots", 20, "--alpha", 0.5, "--dt", 0.01)
    types = {"spectral_radius": float, "stable": bool, "paper_bound": float,
             "paper_bound_holds": bool, "max_stable_delta": float, "best_delta": float,
             "best_spectral_radius": float}
    for key, typ in types.items():
        assert isinstance(d[key], typ), key
    assert d["stable"] and d["max_stable_delta"] == 1.0
    f = call_json(capsys, "stability", "-n", 20, "--alpha", 0.5, "--dt", 0.05, "--phase",
                  "formation", "--strategy", "two-instant")
    assert f["stable"] is False and abs(f["max_stable_delta"] - 0.0030826663) < 1e-9


def test_stability_human_output(capsys):
    rc, out, err = call(capsys, "stability", "-n", 20, "--alpha", 0.5, "--dt", 0.01, "--sigma", 2)
    assert rc == 0 and "spectral radius" in out and "Theorem 3" in out


def test_run_builtin_json_and_files(tmp_path, capsys):
    out_dir = tmp_path / "tri"
    d = call_json(capsys, "run", "triangle-7", "--out", out_dir)
    assert d["robots"] == 7 and d["vertices"] == [0, 2, 5]
    assert [c["estimate"] for c in d["chains"]] == [2, 3, 2]
    for c in d["chains"]:
        assert set(c) >= {"from", "to", "robots", "estimate", "stopped_step"}
        assert isinstance(c["stopped_step"], int)
    assert isinstance(d["estimation_steps"], int) and d["estimation_steps"] > 0
    assert isinstance(d["formation_converged_step"], int)
    assert isinstance(d["final_vertex_error"], float) and d["final_vertex_error"] < 1e-9
    assert isinstance(d["final_max_speed"], float)
    assert json.loads((out_dir / "summary.json").read_text()) == d
    for name in ("snapshots.png", "vertex_errors.png", "vertex_speeds.png", "estimates.png",
                 "formation.png"):
        data = (out_dir / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert (out_dir / "trajectories.npz").stat().st_size > 0
    header = (out_dir / "trajectories.csv").read_text().splitlines()[0]
    assert header == "time,phase,robot,x,y,vx,vy"


def test_run_skip_estimation(capsys):
    d = call_json(capsys, "run", "triangle-7", "--skip-estimation")
    assert all(c["estimate"] is None and c["stopped_step"] is None for c in d["chains"])
    assert d["estimation_steps"] == 0


def test_run_hexagon_human(capsys):
    rc, out, err = call(capsys, "run", "hexagon-120", "--quiet")
    assert rc == 0, err
    assert "within tolerance" in out and "WRONG" not in out


SCENARIO = """
robots = 12
vertices = [0, 4, 8]
{shape}
[estimation]
alpha = {alpha}
dt = 0.01
[formation]
sigma = {sigma}
alpha = 0.3
dt = 0.1
max_steps = 3000
[initial]
{initial}
"""


def write_scenario(tmp_path, shape="polygon = [[0, 0], [4, 0], [2, 3]]", alpha="0.5", sigma=1,
                   initial="seed = 3", extra=""):
    f = tmp_path / "s.toml"
    f.write_text(SCENARIO.format(shape=shape, alpha=alpha, sigma=sigma, initial=initial) + extra)
    return f


def test_run_toml_scenario(tmp_path, capsys):
    d = call_json(capsys, "run", write_scenario(tmp_path))
    assert [c["estimate"] for c in d["chains"]] == [4, 4, 4]
    assert d["formation_converged_step"] is not None


def test_run_positions_file(tmp_path, capsys):
    (tmp_path / "start.csv").write_text("\n".join(f"{i},{(i * 7) % 5}" for i in range(12)))
    f = write_scenario(tmp_path, initial='positions = "start.csv"')
    d = call_json(capsys, "run", f)
    assert d["final_vertex_error"] < 1e-6
    (tmp_path / "start.csv").write_text("1,2\n")
    assert_one_line_error(*call(capsys, "run", f), "expected 12 rows")
    (tmp_path / "start.csv").write_text("\n".join(["1,2"] * 11 + ["x,1"]))
    assert_one_line_error(*call(capsys, "run", f), "not a number")
    (tmp_path / "start.csv").write_text("\n".join(["1,2"] * 11 + ["inf,1"]))
    assert_one_line_error(*call(capsys, "run", f), "finite")


@pytest.mark.parametrize("kwargs,fragment", [
    ({"shape": "r_star = [[1, 0], [0, 1], [-1, 0]]"}, "polygon not closed"),
    ({"shape": "r_star = [[1, 0], [-1, 0]]"}, "2 entries but there are 3"),
    ({"shape": "polygon = [[0, 0], [4, 0]]"}, "at least 3 vertices"),
    ({"shape": "polygon = [[0, 0], [4, 0], [4, 0]]"}, "repeated"),
    ({"shape": "polygon = [[0, 0], [2, 0], [4, 0]]"}, "collinear"),
    ({"shape": "r_star = [[1, 0], [0, 0], [-1, 0]]"}, "repeated"),
    ({"alpha": "-0.5"}, "alpha must be a finite number > 0"),
    ({"alpha": "nan"}, "alpha must be a finite number > 0"),
    ({"alpha": "inf"}, "alpha must be a finite number > 0"),
    ({"alpha": "0"}, "alpha must be a finite number > 0"),
    ({"sigma": 3}, "sigma"),
    ({"extra": "\n[formation2]\nx = 1\n"}, "unknown key 'formation2'"),
    ({"initial": "seed = 1\ncolour = 'red'"}, "unknown key 'colour' in [initial]"),
    ({"initial": "spread = -1"}, "spread must be a finite number > 0"),
])
def test_bad_scenarios(tmp_path, capsys, kwargs, fragment):
    f = write_scenario(tmp_path, **kwargs)
    assert_one_line_error(*call(capsys, "run", f), fragment)


@pytest.mark.parametrize("vertices,fragment", [
    ("[0, 6]", "at least 3 vertex robots"),
    ("[0, 4, 4]", "duplicated"),
    ("[0, 4, 12]", "out of range"),
    ("[0, 8, 4]", "not in ring order"),
    ("[0, -1, 4]", "out of range"),
])
def test_bad_vertices(tmp_path, capsys, vertices, fragment):
    text = write_scenario(tmp_path).read_text().replace("vertices = [0, 4, 8]",
                                                        f"vertices = {vertices}")
    (tmp_path / "s.toml").write_text(text)
    assert_one_line_error(*call(capsys, "run", tmp_path / "s.toml"), fragment)


def test_bad_dt_in_estimation_section(tmp_path, capsys):
    text = write_scenario(tmp_path).read_text().replace("dt = 0.01", "dt = -1")
    (tmp_path / "s.toml").write_text(text)
    assert_one_line_error(*call(capsys, "run", tmp_path / "s.toml"), "estimation.dt")


def test_invalid_toml_and_missing_file(tmp_path, capsys):
    f = tmp_path / "broken.toml"
    f.write_text("robots = 5\nvertices = [0, 1,\n")
    assert_one_line_error(*call(capsys, "run", f), "invalid TOML")
    assert_one_line_error(*call(capsys, "run", tmp_path / "none.toml"), "no scenario file")


def test_unstable_run_refused_then_forced(tmp_path, capsys):
    f = write_scenario(tmp_path, sigma=2)
    text = f.read_text().replace("alpha = 0.3", "alpha = 2.0")
    f.write_text(text)
    assert_one_line_error(*call(capsys, "run", f), "unstable", "chain 0", "formation phase",
                          "alpha*dt <")
    text = text.replace("max_steps = 3000", "max_steps = 50")
    f.write_text(text)
    d = call_json(capsys, "run", f, "--force")
    assert d["stable"] is False


@pytest.mark.parametrize("args,fragment", [
    (["estimate"], "Missing option"),
    (["estimate", "--robots", "x"], "valid integer"),
    (["estimate", "--robots", "1"], "--robots must be >= 2"),
    (["estimate", "--robots", "5", "--alpha", "nan"], "--alpha must be"),
    (["estimate", "--robots", "5", "--dt", "0"], "--dt must be"),
    (["estimate", "--robots", "5", "--dt", "-inf"], "--dt must be"),
    (["estimate", "--robots", "5", "--strategy", "quick"], "unknown strategy"),
    (["estimate", "--robots", "5", "--max-steps", "0"], "--max-steps"),
    (["stability", "--robots", "5", "--alpha", "1", "--dt", "1", "--phase", "x"],
     "unknown phase"),
    (["stability", "--robots", "5", "--alpha", "1", "--dt", "1", "--sigma", "3"], "--sigma"),
    (["stability", "--robots", "0", "--alpha", "1", "--dt", "1", "--phase", "formation"],
     "--robots must be >= 1"),
    (["run", "no-such-scenario"], "no scenario file"),
    (["frobnicate"], "No such command"),
])
def test_bad_cli_input(capsys, args, fragment):
    assert_one_line_error(*call(capsys, *args), fragment)


def test_console_script_end_to_end(tmp_path):
    """The installed entry point: no traceback, exit 2, one line."""
    exe = [sys.executable, "-m", "polyformation.cli"]
    p = subprocess.run(exe + ["estimate", "--robots", "abc"], capture_output=True, text=True)
    assert p.returncode == 2 and p.stdout == "" and len(p.stderr.strip().splitlines()) == 1
    p = subprocess.run(exe + ["estimate", "--robots", "6", "--json"], capture_output=True,
                       text=True)
    assert p.returncode == 0 and json.loads(p.stdout)["declared_estimate"] == 6


def _fewer_steps(monkeypatch, name, steps=20):
    """The bench's grid ``name`` with at most ``steps`` steps a case: the command's rows and
    table are what these tests check, not the rates."""
    from polyformation.studies import bench

    grid = getattr(bench, name)
    monkeypatch.setattr(bench, name, lambda *a, **k: [
        (*c[:5], min(c[5], steps), *c[6:]) for c in grid(*a, **k)])


def test_bench_rows_and_table(capsys, monkeypatch):
    """`bench --json`: one row per engine, phase and sigma, with the documented fields and a
    positive rate; the table compares with NumPy only where NumPy ran."""
    _fewer_steps(monkeypatch, "default_cases")
    rows = call_json(capsys, "bench", "--quick", "-n", "200", "--backend", "numpy",
                     "--backend", "fused")
    assert {(r["backend"], r["phase"], r["sigma"]) for r in rows} == {
        (e, p, s) for e in ("numpy", "fused") for p in ("estimation", "formation")
        for s in (1, 2)}
    for r in rows:
        assert set(r) == {"backend", "phase", "sigma", "robots", "batch", "steps",
                          "robot_steps_per_s", "peak_mem_bytes", "state_bytes", "law",
                          "strategy"}
        assert r["robots"] == 200 and r["batch"] == 1 and r["robot_steps_per_s"] > 0
        assert r["peak_mem_bytes"] > 0
    from polyformation.cli import bench_table

    both = bench_table(rows).splitlines()[1:]
    # a ratio, either way round (on a loaded machine the fused kernel may lose at 200 robots)
    assert all(re.fullmatch(r"[\d.]+x|1/[\d.]+", line.split()[6]) for line in both)
    alone = bench_table([r for r in rows if r["backend"] == "fused"]).splitlines()[1:]
    assert len(alone) == 4 and all(line.split()[6] == "-" for line in alone)
    assert_one_line_error(*call(capsys, "bench", "--backend", "gpu"), "unknown backend")


def test_bench_progress_counts_every_run():
    from polyformation.studies.bench import measure_all, runs_made

    cases = [("numpy", "formation", 1, 50, 1, 5), ("python", "estimation", 2, 50, 1, 5)]
    ticks = []
    measure_all(cases, repeats=2, progress=ticks.append)
    assert sum(ticks) == runs_made(cases, repeats=2) == 8


def test_bench_mission_rows_name_the_backend_and_the_ratio(capsys, monkeypatch):
    _fewer_steps(monkeypatch, "mission_cases")
    rows = call_json(capsys, "bench", "--mission", "--quick", "--batch", "3")
    # one row per backend, and per strategy (estimation) or law (formation), each named
    assert sorted((r["backend"], r["phase"], r["strategy"] if r["phase"] == "estimation"
                   else r["law"]) for r in rows) == sorted(
        [(e, "estimation", s) for e in ("mission-numpy", "mission-fused")
         for s in ("latest", "two-instant", "two-instant-as-printed", "echo", "token")]
        + [(e, "formation", law) for e in ("mission-numpy", "mission-fused")
           for law in ("paper", "fast", "cascade")])
    assert all(r["batch"] == 3 and r["robots"] == 120 and r["robot_steps_per_s"] > 0
               for r in rows)
    from polyformation.cli import bench_table

    lines = bench_table(rows).splitlines()[1:]
    assert all(line.split("MB")[0].split()[-2].endswith("x") for line in lines), lines
    assert_one_line_error(*call(capsys, "bench", "--mission", "--backend", "fused"),
                          "unknown backend")
    rc, out, err = call(capsys, "bench", "--mission", "--engine", "fused")  # the former name
    assert rc == 2 and err.splitlines() == ["polyform: notice: bench --engine is now called "
                                            "--backend", "polyform: error: unknown backend "
                                            "'fused' (choose from mission-fused, mission-numpy)"]
    assert_one_line_error(*call(capsys, "bench", "--batch", "0"), "--batch must be in")


@pytest.mark.parametrize("out, fragment", [("/proc/x", "cannot make the folder /proc/x"),
                                           ("/dev/null", "it is a file, not a folder")])
def test_unwritable_output_is_refused_before_any_work(out, fragment, capsys):
    assert_one_line_error(*call(capsys, "run", "triangle-7", "--out", out), fragment)
    assert_one_line_error(*call(capsys, "robustness", "--quick", "--out", out), fragment)


def test_output_files_in_unwritable_places_are_refused_in_one_line(capsys, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('kind = "run"\nbase = "triangle-7"\n[grid]\n"initial.seed" = [0, 1]\n')
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out, fragment in (("/proc/x.csv", "cannot write to /proc: the folder exists but "
                                          "takes no new files"),
                          (f"{afile}/x.csv", "it is a file, not a folder"),
                          ("/proc/nope/x.csv", "cannot make the folder /proc/nope")):
        assert_one_line_error(*call(capsys, "sweep", str(spec), "--out", out, "--serial"),
                              fragment)
    assert_one_line_error(*call(capsys, "animate", "triangle-7", "--out", "/proc/x.gif"),
                          "cannot write to /proc: the folder exists but takes no new files")


def test_mission_json_lists_chains_and_max_steps_runs_them_all(capsys):
    d = call_json(capsys, "run", "triangle-7", "--loss", "0.05", "--stale-messages",
                  "alternate")
    assert [(c["from"], c["to"], c["robots"], c["estimate"]) for c in d["chains"]] == [
        (0, 2, 2, 2), (2, 5, 3, 3), (5, 0, 2, 2)]
    assert all(isinstance(c["stopped_step"], int) for c in d["chains"])
    assert d["steps"] < d["formation_start"] + 1500  # it ended once formed
    full = call_json(capsys, "run", "triangle-7", "--loss", "0.05", "--stale-messages",
                     "alternate", "--max-steps", "1500")
    assert full["steps"] == full["formation_start"] + 1500


def test_version_option(capsys):
    rc, out, err = call(capsys, "--version")
    assert rc == 0 and out.strip().startswith("polyform ") and out.split()[1][0].isdigit()


def test_an_interrupted_run_leaves_no_empty_output_folder(capsys, tmp_path, monkeypatch):
    import polyformation.sim.simulation as simulation

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(simulation, "run_scenario", interrupted)
    out = tmp_path / "runs" / "tri"
    rc, _, err = call(capsys, "run", "triangle-7", "--out", out)
    assert rc == 130 and err.strip() == "polyform: interrupted"
    assert not (tmp_path / "runs").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "old.txt").write_text("mine")
    rc, _, _ = call(capsys, "run", "triangle-7", "--out", kept)
    assert rc == 130 and (kept / "old.txt").read_text() == "mine"


def test_robustness_prints_tables_not_python_reprs(capsys, monkeypatch, tmp_path):
    from types import SimpleNamespace

    import polyformation.studies.robustness as rob

    mission = SimpleNamespace(name="hexagon-120", recovery=lambda: [
        {"event": "robot 7 leaves", "recovery_time": 12.5},
        {"event": "a robot joins", "recovery_time": None}])
    study = {"tolerates": {"estimation_loss": {"latest, reuse": None, "latest, alternate": 0.1},
                           "formation_delay": 3},
             "join_leave": mission, "elapsed_s": 1.0}
    monkeypatch.setattr(rob, "build_study", lambda **k: study)
    monkeypatch.setattr(rob, "write_robustness", lambda s, out: [])
    rc, out, err = call(capsys, "robustness", "--out", tmp_path, "--quiet")
    assert rc == 0 and "{" not in out and "'" not in out
    lines = out.splitlines()
    assert lines[0].split() == ["what", "estimator,", "stale", "messages", "tolerates", "up",
                                "to"]
    assert any(line.startswith("estimation, loss probability") and line.endswith("none")
               and "latest, reuse" in line for line in lines)
    assert any("delay [steps]" in line and line.endswith("3") for line in lines)
    assert any(line.startswith("robot 7 leaves") and line.endswith("12.5") for line in lines)
    assert any(line.startswith("a robot joins") and line.endswith("never") for line in lines)


def test_bench_table_gives_a_slow_backend_a_ratio_that_reads():
    from polyformation.cli import bench_table

    row = dict(phase="formation", sigma=1, robots=1000, batch=1, peak_mem_bytes=1e6,
               state_bytes=1e5)
    rows = [dict(row, backend="numpy", robot_steps_per_s=2.3e7),
            dict(row, backend="python", robot_steps_per_s=1e4)]
    python_line = bench_table(rows).splitlines()[2]
    assert python_line.split()[6] == "1/2,300" and "0.00x" not in python_line


def test_every_built_in_scenario_is_listed_in_run_help_and_the_docs(capsys):
    from pathlib import Path

    from polyformation.io.scenario import BUILTIN, BUILTIN_ABOUT

    assert set(BUILTIN_ABOUT) == set(BUILTIN)
    rc, out, _ = call(capsys, "run", "--help")
    page = (Path(__file__).parent.parent / "docs" / "scenarios.md").read_text()
    flat = " ".join(out.split())
    for name in BUILTIN:
        assert name in flat and f"| `{name}` |" in page, name


def test_the_readme_main_job_installs_the_core_only_and_runs_without_the_extras(tmp_path):
    """The README's first command installs no extra; the main job's command runs with none of
    them importable (here with a 7-robot ring, the same code path)."""
    import re
    from pathlib import Path

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    first, second = re.findall(r"```bash\n(.*?)\n```", readme, re.S)[:2]
    assert first == "python -m pip install . && polyform run hexagon-120 --out runs/hexagon-120"
    assert second == 'python -m pip install ".[test]" && python -m pytest'
    code = ("import sys\n"
            "for m in ('numba', 'dask', 'distributed', 'zenoh', 'msgspec', 'crazyflow', 'cflib',"
            " 'pandas', 'imageio_ffmpeg', 'playwright'):\n"
            "    sys.modules[m] = None\n"
            "from polyformation.cli import main\n"
            f"sys.exit(main(['run', 'triangle-7', '--out', {str(tmp_path / 'tri')!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "wrote 10 files" in p.stdout
    for name in ("summary.json", "trajectories.npz", "trajectories.csv", "result.npz",
                 "run.json", "snapshots.png", "formation.png", "estimates.png",
                 "vertex_errors.png", "vertex_speeds.png"):
        assert (tmp_path / "tri" / name).is_file(), name
        assert f"`{name}`" in readme, name


def test_run_takes_the_backend_and_the_summary_names_it(capsys):
    s = call_json(capsys, "run", "triangle-7", "--backend", "numpy", "-q")
    assert s["backend"] == {"estimation": "numpy", "formation": "numpy"}
    m = call_json(capsys, "run", "triangle-7", "--max-speed", "0.5", "--backend", "per-robot",
                  "-q")
    assert m["backend"] == {"estimation": "per_robot", "formation": "per_robot"}
    assert_one_line_error(*call(capsys, "run", "triangle-7", "--backend", "gpu"),
                          "unknown backend 'gpu' (choose from auto, numpy, fused, per_robot)")
    assert_one_line_error(*call(capsys, "run", "triangle-7", "--backend", "per_robot"),
                          "the per_robot backend runs missions")


def test_a_compiled_backend_without_numba_is_one_line(capsys, monkeypatch):
    from polyformation.sim import fused

    monkeypatch.setattr(fused, "available", lambda: False)
    for extra in ([], ["--max-speed", "0.5"]):  # the phase engine, a mission
        assert_one_line_error(*call(capsys, "run", "triangle-7", "--backend", "fused", *extra),
                              "needs numba: pip install 'polyformation[compiled]'")


def test_variants_lists_every_registry(capsys):
    table = call_json(capsys, "variants")
    names = {kind: [v["name"] for v in rows] for kind, rows in table.items()}
    assert names["formation laws"][:2] == ["paper", "fast"]
    assert names["counting strategies"] == ["latest", "two-instant", "two-instant-as-printed",
                                            "echo", "token"]
    assert names["backends"] == ["auto", "numpy", "fused", "per_robot"]
    assert names["bodies"] == ["kinematic", "crazyflow", "cflib"]
    assert names["transports"] == ["zenoh", "loopback"]
    echo = next(v for v in table["counting strategies"] if v["name"] == "echo")
    assert echo["former_names"] == ["fast"]
    rc, out, err = call(capsys, "variants")
    assert rc == 0 and "echo" in out and "(formerly fast)" in out
