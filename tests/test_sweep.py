"""polyform sweep: Dask equals serial, resume after a kill loses nothing, bad specs refused."""

import signal
import subprocess
import sys
import time

import pytest

from polyformation.cli import main
from polyformation.studies.sweep import load_spec, read_rows, run_sweep

SPEC = """
kind = "estimate"
[grid]
robots = [3, 4, 5, 6, 7, 8]
strategy = ["latest", "two-instant"]
seed = {start = 0, count = 2}
"""


def table(path):
    rows = read_rows(path)
    return sorted((r["run_id"], r["estimate"], r["stopped_step"], r["settled_step"])
                  for r in rows)


@pytest.fixture
def spec_file(tmp_path):
    f = tmp_path / "spec.toml"
    f.write_text(SPEC)
    return f


def test_local_cluster_equals_serial(spec_file, tmp_path, capsys):
    spec = load_spec(spec_file)
    serial = tmp_path / "serial.csv"
    run_sweep(spec, serial, serial=True)
    assert main(["sweep", str(spec_file), "--out", str(tmp_path / "dask.csv"), "--workers", "2",
                 "--quiet"]) == 0
    a, b = table(serial), table(tmp_path / "dask.csv")
    assert len(a) == 24 and a == b
    assert all(r["correct"] == "True" for r in read_rows(serial))


@pytest.mark.slow
def test_existing_scheduler(spec_file, tmp_path, capsys):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        assert main(["sweep", str(spec_file), "--out", str(tmp_path / "s.csv"), "--scheduler",
                     cluster.scheduler_address, "--json"]) == 0
    out, _ = capsys.readouterr()
    assert '"ran": 24' in out
    serial = tmp_path / "serial.csv"
    run_sweep(load_spec(spec_file), serial, serial=True)
    assert table(tmp_path / "s.csv") == table(serial)


@pytest.mark.slow
def test_killed_and_resumed_gives_the_complete_table(tmp_path):
    spec = tmp_path / "big.toml"
    spec.write_text(SPEC.replace("robots = [3, 4, 5, 6, 7, 8]",
                                 "robots = [3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]"))
    out = tmp_path / "s.csv"
    cmd = [sys.executable, "-m", "polyformation.cli", "sweep", str(spec), "--out", str(out),
           "--serial", "--quiet"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    while time.time() < deadline and len(read_rows(out)) < 6:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    partial = read_rows(out)
    assert 0 < len(partial) < 48
    with out.open("a") as f:  # a torn last line, as a crash mid-write leaves
        f.write("deadbeef,3,lat")
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = read_rows(out)
    ids = [x["run_id"] for x in rows]
    assert len(ids) == 48 and len(set(ids)) == 48
    assert {x["run_id"] for x in partial} <= set(ids)
    full = tmp_path / "ref.csv"
    run_sweep(load_spec(spec), full, serial=True)
    assert table(out) == table(full)
    # and once more: nothing left to do
    r = subprocess.run(cmd + ["--json"], capture_output=True, text=True)
    assert '"ran": 0' in r.stdout and '"skipped": 48' in r.stdout


def test_run_kind_sweep(tmp_path, capsys):
    f = tmp_path / "run.toml"
    f.write_text('kind = "run"\nbase = "triangle-7"\n[grid]\n"formation.sigma" = [1, 2]\n'
                 '"initial.seed" = [0, 1]\n')
    assert main(["sweep", str(f), "--out", str(tmp_path / "r.csv"), "--serial", "--quiet"]) == 0
    rows = read_rows(tmp_path / "r.csv")
    assert len(rows) == 4
    assert {r["formation.sigma"] for r in rows} == {"1", "2"}
    assert all(r["estimates"] == "[2, 3, 2]" and r["correct"] == "True" for r in rows)


@pytest.mark.parametrize("text,fragment", [
    ('kind = "estimate"\n', "[grid]"),
    ('kind = "fast"\n[grid]\nrobots = [3]\n', "kind must be"),
    ('kind = "estimate"\n[grid]\ncolour = [1]\n', "not a parameter"),
    ('kind = "estimate"\n[grid]\nrobots = [1]\n', "robots must be"),
    ('kind = "estimate"\n[grid]\nrobots = [5]\nalpha = [-1]\n', "alpha must be"),
    ('kind = "estimate"\n[grid]\nrobots = [5]\nseed = {start = 0}\n', "a range is"),
    ('kind = "run"\n[grid]\nrobots = [5]\n', "needs base"),
    ('kind = "run"\nbase = "triangle-7"\n[grid]\n"formation.alpha" = [0]\n', "alpha"),
    ('kind = "estimate"\nextra = 1\n[grid]\nrobots = [5]\n', "unknown key"),
])
def test_bad_specs(tmp_path, capsys, text, fragment):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    rc = main(["sweep", str(f), "--out", str(tmp_path / "o.csv"), "--serial"])
    out, err = capsys.readouterr()
    assert rc == 2 and fragment in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()


def test_example_spec_is_valid():
    from pathlib import Path

    root = Path(__file__).parent.parent / "examples" / "sweeps"
    spec = load_spec(root / "fig4-1000-seeds.toml")
    assert len(spec.points()) == 26 * 2 * 1000
    assert len(load_spec(root / "hexagon-sigma-seeds.toml").points()) == 30


@pytest.mark.slow
@pytest.mark.parametrize("whole_group", [True, False])
def test_ctrl_c_closes_the_cluster_quietly_and_the_csv_resumes(tmp_path, whole_group):
    """A terminal's Ctrl-C reaches the launcher and its Dask workers (the whole process
    group); ``kill -INT`` the launcher alone. Either way: one line, exit 130, a valid CSV,
    and the same command finishes it."""
    import os

    spec = tmp_path / "big.toml"
    spec.write_text(SPEC.replace("robots = [3, 4, 5, 6, 7, 8]",
                                 "robots = [20, 21, 22, 23, 24, 25, 26]").replace(
                    "count = 2", "count = 30"))
    out = tmp_path / "s.csv"
    cmd = [sys.executable, "-m", "polyformation", "sweep", str(spec), "--out", str(out),
           "--workers", "2", "--quiet"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and len(read_rows(out)) < 20:
            time.sleep(0.1)
        assert len(read_rows(out)) >= 20, "the sweep did not start"
        if whole_group:
            os.killpg(p.pid, signal.SIGINT)
        else:
            p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130 and err.strip() == "polyform: interrupted", err
    partial = read_rows(out)
    assert 0 < len(partial) < 420
    r = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = read_rows(out)
    assert len(rows) == 420 and len({x["run_id"] for x in rows}) == 420
