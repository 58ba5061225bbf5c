"""Hostile input never gives a traceback: property-based tests of the scenario loader and of
every CLI command, atomic writes, and Ctrl-C."""

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyformation.cli import app, main
from polyformation.errors import InputError
from polyformation.io.files import atomic_write_bytes
from polyformation.io.scenario import BUILTIN, Scenario, load_scenario

# Derandomized, so that the suite is the same on every machine; POLYFORM_FUZZ_EXAMPLES=5000
# python -m pytest tests/test_hostile.py searches longer.
FUZZ = int(os.environ.get("POLYFORM_FUZZ_EXAMPLES", 0))
SETTINGS = settings(max_examples=FUZZ or 60, deadline=None, derandomize=not FUZZ,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ---------------------------------------------------------------- a tiny TOML writer
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(data: dict) -> str:
    return "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data.items()) + "\n"


# ---------------------------------------------------------------- strategies
numbers = st.one_of(st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([0, 1, 2, 3, 7, -1, 0.5, 1e-300, 1e300]))
scalars = st.one_of(numbers, st.booleans(), st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12)
KEYS = list(Scenario.model_fields) + ["bogus"]
SECTION_KEYS = {
    "estimation": ["strategy", "alpha", "dt", "max_steps", "stale_messages", "smoothing", "x"],
    "formation": ["sigma", "alpha", "dt", "tolerance", "max_steps", "x"],
    "initial": ["seed", "spread", "positions", "x"],
    "perturbations": ["noise_position", "noise_velocity", "max_speed", "delay", "loss",
                      "crashes", "seed", "x"],
}
event = st.fixed_dictionaries({"step": st.one_of(st.integers(-3, 30000), values)}, optional={
    "leave": st.one_of(st.integers(-2, 10), values),
    "join": st.one_of(st.fixed_dictionaries({"after": st.integers(-1, 9),
                                             "position": st.lists(numbers, max_size=3)}),
                      values),
    "r_star": st.one_of(st.lists(st.lists(numbers, min_size=2, max_size=2), max_size=5), values),
    "vertices": st.one_of(st.lists(st.integers(-1, 9), max_size=5), values)})


@st.composite
def scenario_dicts(draw):
    """Mostly plausible scenarios (a built-in, mutated) and some junk."""
    base = dict(BUILTIN[draw(st.sampled_from(sorted(BUILTIN)))])
    for _ in range(draw(st.integers(0, 4))):
        key = draw(st.sampled_from(KEYS))
        if key in SECTION_KEYS:
            section = dict(base.get(key) or {})
            for _ in range(draw(st.integers(1, 3))):
                section[draw(st.sampled_from(SECTION_KEYS[key]))] = draw(values)
            base[key] = section
        elif key == "events":
            base[key] = draw(st.lists(event, max_size=3))
        elif key in ("robots",):
            base[key] = draw(st.one_of(st.integers(-5, 10**12), values))
        elif key in ("vertices",):
            base[key] = draw(st.one_of(st.lists(st.integers(-2, 130), max_size=7),
                                       st.just("auto"), values))
        else:
            base[key] = draw(values)
    for key in draw(st.lists(st.sampled_from(KEYS), max_size=2)):
        base.pop(key, None)
    return base


@SETTINGS
@given(scenario_dicts())
def test_scenario_loader_never_crashes(data):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s.toml"
        path.write_text(to_toml(data))
        try:
            sc = load_scenario(str(path))
        except InputError as e:
            msg = str(e)
            assert msg and "\n" not in msg and "Traceback" not in msg
        else:
            assert isinstance(sc, Scenario)


@SETTINGS
@given(st.binary(max_size=200))
def test_scenario_loader_on_arbitrary_bytes(blob):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "s.toml"
        path.write_bytes(blob)
        try:
            load_scenario(str(path))
        except InputError as e:
            assert "\n" not in str(e)


# ---------------------------------------------------------------- every CLI command
def _commands():
    import typer.main

    return sorted(typer.main.get_command(app).commands)


COMMANDS = _commands()
JUNK = ["", "-", "--", "x", "nan", "inf", "-inf", "-1", "0", "1", "2", "3", "7", "0.5", "1e308",
        "1e-320", "é", "20", "triangle-7", "hexagon-120", "regular:4", "star:5:0.4",
        "/nonexistent/file.toml", "/dev/null", ".", "3@2", "a@b", "latest", "two-instant",
        "formation", "estimation", "reuse", "alternate", "auto", "0,2,5", "fused", "numpy"]


def _option_names(command_name):
    import typer.main

    cmd = typer.main.get_command(app).commands[command_name]
    names = []
    for p in cmd.params:
        names.extend(o for o in p.opts if o.startswith("-"))
    return [n for n in names if n not in ("--help", "-h")]


#: The lines a command writes on stderr before it runs: where a live view or a ROS 2 node
#: serves (``--live``, ``--ros2``).
ANNOUNCEMENTS = ("live view: ws://", "ROS 2: ")


class _Timeout(Exception):
    pass


@st.composite
def command_lines(draw):
    name = draw(st.sampled_from(COMMANDS))
    opts = _option_names(name)
    args = [name]
    for _ in range(draw(st.integers(0, 5))):
        kind = draw(st.integers(0, 3))
        if kind == 0 or not opts:
            args.append(draw(st.sampled_from(JUNK)))
        else:
            args.append(draw(st.sampled_from(opts)))
            if kind < 3:
                args.append(draw(st.one_of(st.sampled_from(JUNK), st.text(max_size=6))))
    return args


def _fails_cleanly(args, capsys, alarm: float) -> None:
    """Exit 0, or 2 with exactly one line on stderr; a run that is still going after ``alarm``
    seconds gets a Ctrl-C (SIGINT, which the command holds through an import, a numba compile
    or a Dask cluster's start) and must stop with 130 and one line."""
    capsys.readouterr()
    with tempfile.TemporaryDirectory() as d:
        cwd = os.getcwd()
        os.chdir(d)

        def stop(signum, frame):
            os.kill(os.getpid(), signal.SIGINT)

        old = signal.signal(signal.SIGALRM, stop)
        signal.setitimer(signal.ITIMER_REAL, alarm)
        try:
            rc = main(args)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
            os.chdir(cwd)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    assert rc in (0, 2, 130), (args, rc, err)
    if rc != 0:
        # (what a command announces before it runs, where it serves: not an error line)
        lines = [ln for ln in err.strip().splitlines() if not ln.startswith(ANNOUNCEMENTS)]
        assert len(lines) == 1, (args, err)
        assert lines[0].startswith("polyform: "), lines[0]


@settings(max_examples=FUZZ or 40, deadline=None, derandomize=not FUZZ,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(args=command_lines())
def test_every_command_fails_cleanly(args, capsys):
    """The fuzzer's quick pass: 40 command lines, interrupted after 1 s."""
    _fails_cleanly(args, capsys, 1.0)


@pytest.mark.slow
@settings(max_examples=FUZZ or 150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(args=command_lines())
def test_every_command_fails_cleanly_at_length(args, capsys):
    """The full pass: 150 command lines, interrupted after 3 s."""
    _fails_cleanly(args, capsys, 3.0)


# ---------------------------------------------------------------- atomic writes
def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    atomic_write_bytes(target, b"old complete file")

    def fail(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old complete file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_ctrl_c_during_run_exits_130_and_keeps_the_previous_results(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    first = subprocess.run([sys.executable, "-m", "polyformation.cli", "run", "triangle-7",
                            "--out", str(out), "--quiet"], capture_output=True, text=True,
                           env=env)
    assert first.returncode == 0, first.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # a mission of 120 robots for a million formation steps: minutes, so still going
    long = dict(BUILTIN["hexagon-120"])
    long["formation"] = {**long["formation"], "max_steps": 1_000_000}
    long["perturbations"] = {"noise_position": 1e-6}
    spec = tmp_path / "long.toml"
    spec.write_text(to_toml(long))
    proc = subprocess.Popen([sys.executable, "-m", "polyformation.cli", "run", str(spec),
                             "--out", str(out), "--quiet", "--max-steps", "1000000"],
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(6.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, (stdout, stderr)
    assert stderr.strip().splitlines() == ["polyform: interrupted"], (stdout, stderr)
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert after == before  # nothing half-written, no temporary files left


def test_ctrl_c_inside_numbas_compiler_is_raised_once_the_compile_is_done():
    """An interrupt inside numba's compiler breaks it (a traceback, or the interrupt lost):
    the command's handler holds it until the compiler's outermost lock is let go."""
    import numba
    from numba.core.compiler_lock import global_compiler_lock

    from polyformation import interrupts

    seen = []
    with interrupts.held_while_compiling(signal.SIGINT):
        assert signal.getsignal(signal.SIGINT) is interrupts.raise_interrupt
        with pytest.raises(KeyboardInterrupt):
            with global_compiler_lock:
                with global_compiler_lock:  # a compile inside a compile, as numba's are
                    signal.raise_signal(signal.SIGINT)
                    signal.raise_signal(signal.SIGINT)  # pressed twice: one interrupt
                    seen.append("held inside")
                seen.append("held past the inner compile")
            seen.append("not raised at the end")
        assert seen == ["held inside", "held past the inner compile"]
        assert not interrupts._HELD
        with pytest.raises(KeyboardInterrupt):  # outside the compiler: at once
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert numba.njit(lambda x: x + 1)(1) == 2  # later compiles are left alone


def test_ctrl_c_inside_numbas_own_python_code_comes_once_it_is_done():
    """Compiled code calls back into numba's Python code to unbox its arguments (a cfunc's
    address, a signature unpickled); an interrupt there leaves a NULL argument and the kernel
    call fails with an unrelated TypeError: it is raised once that code is done."""
    import time

    from polyformation.interrupts import held_while_compiling

    glue = compile("import signal\nsignal.raise_signal(signal.SIGINT)\ndone = True\n",
                   os.path.join(os.sep, "site", "numba", "core", "serialize.py"), "exec")
    ns: dict = {}
    with held_while_compiling(signal.SIGINT):
        with pytest.raises(KeyboardInterrupt):
            exec(glue, ns)  # not raised inside it
            time.sleep(2.0)  # (it comes again 50 ms later, here)
    assert ns.get("done") is True


def test_ctrl_c_inside_an_import_comes_once_the_import_is_done(tmp_path, monkeypatch):
    """An interrupt in the middle of an import would leave the module half made in
    sys.modules (the next import of it fails): it is raised once the import is done."""
    from polyformation.interrupts import held_while_compiling

    name = f"slow_module_{os.getpid()}"
    (tmp_path / f"{name}.py").write_text(
        "import os, signal, time\nos.kill(os.getpid(), signal.SIGINT)\ntime.sleep(0.3)\n"
        "DONE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        with held_while_compiling(signal.SIGINT):
            __import__(name)
            time.sleep(5.0)
    assert sys.modules[name].DONE and 0.3 <= time.monotonic() - t0 < 2.0


def test_ctrl_c_during_a_real_compile_comes_after_the_compile():
    """A real compile, interrupted in its lowering pass: the function is compiled to the end
    (not left half-done in numba's caches), and then the interrupt is raised."""
    import numba
    from numba.core import event

    from polyformation import interrupts

    class _CtrlC(event.Listener):  # Ctrl-C pressed while numba lowers the function
        def on_start(self, ev):
            if ev.data["name"].startswith("native_lowering"):
                signal.raise_signal(signal.SIGINT)

        def on_end(self, ev):
            pass

    f = numba.njit(lambda x: 3 * x + 1)
    with interrupts.held_while_compiling(signal.SIGINT):
        with event.install_listener("numba:run_pass", _CtrlC()):
            with pytest.raises(KeyboardInterrupt):
                f(2)
    assert len(f.signatures) == 1 and f(2) == 7


@pytest.mark.slow
def test_ctrl_c_while_numba_compiles_exits_130_in_one_line(tmp_path):
    """A long mission runs on the compiled backend, which with an empty numba cache compiles
    for tens of seconds on this kind of machine, so Ctrl-C 5 s after the start lands inside
    the compiler. Before the handler held it, that ended in a traceback (exit 1)."""
    long = dict(BUILTIN["hexagon-120"])
    long["formation"] = {**long["formation"], "max_steps": 1_000_000}
    long["perturbations"] = {"noise_position": 1e-6}
    spec = tmp_path / "long.toml"
    spec.write_text(to_toml(long))
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    proc = subprocess.Popen([sys.executable, "-m", "polyformation.cli", "run", str(spec),
                             "--out", str(tmp_path / "run"), "--quiet", "--max-steps",
                             "1000000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        time.sleep(5.0)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, (stdout, stderr)
    assert stderr.strip().splitlines() == ["polyform: interrupted"], (stdout, stderr)
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())


@pytest.mark.parametrize("args, fragment", [
    (["estimate", "-n", "20000000"], "robots must be <= 10,000,000"),
    (["estimate", "-n", "5", "--max-steps", "1000000000"], "--max-steps must be in"),
    (["run", "triangle-7", "--delay", "5000"], "delay must be <= 1000"),
    (["run", "--shape", "regular:1000000"], "K must be <= 100,000"),
    (["run", "/tmp/no\x85such.toml"], "no\\x85such"),
    (["sweep", str(Path(__file__).parent.parent / "examples/sweeps/fig4-1000-seeds.toml"),
      "--out", "."],
     "--out must be a file ending in .csv"),
    (["sweep", ".", "--out", "x.csv"], "cannot read sweep spec ."),
])
def test_limits_and_odd_names_give_one_line(args, fragment, capsys):
    assert main(args) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and fragment in err, err


# ------------------------------------------- sweeps, swarm sizes, dry runs, robot processes
SIZES = ["0", "1", "2", "-1", "x", "2.5", "100000", "1000000000", "10000000"]
PATHS = ["/proc/x.csv", "/proc/nope/x.csv", "/dev/null", ".", "", "x.txt", "x.csv", "a/b.csv",
         "/nonexistent/x.parquet"]


@st.composite
def targeted_lines(draw):
    """Command lines aimed at the newcomer's defects: a sweep's output file, a swarm's size,
    a cflib dry run; each with junk options of that command after it."""
    kind = draw(st.sampled_from(["sweep", "swarm", "fly"]))
    if kind == "sweep":
        args = ["sweep", "{spec}", "--out", draw(st.sampled_from(PATHS))]
    elif kind == "swarm":
        args = ["swarm", "{size:" + draw(st.sampled_from(SIZES)) + "}"]
    else:
        args = ["fly", "crazyflie-7", "--body", "cflib", "--dry-run"]
    opts = [o for o in _option_names(kind) if o not in ("--timeout",)]
    for _ in range(draw(st.integers(0, 3))):
        args.append(draw(st.sampled_from(opts)))
        args.append(draw(st.one_of(st.sampled_from(JUNK + PATHS), st.text(max_size=6))))
    return args


def _materialize(args, where: Path) -> list:
    """Write the files a targeted command line names: a valid sweep spec, a swarm scenario of
    the drawn size."""
    out = []
    for a in args:
        if a == "{spec}":
            spec = where / "spec.toml"
            spec.write_text('kind = "estimate"\n[grid]\nrobots = [3, 4]\n')
            a = str(spec)
        elif a.startswith("{size:"):
            size = a[len("{size:"):-1]
            sc = where / "swarm.toml"
            sc.write_text(f'name = "sized"\nrobots = {size}\nshape = "regular:3"\n'
                          'vertices = "auto"\n')
            a = str(sc)
        out.append(a)
    return out


@settings(max_examples=FUZZ or 30, deadline=None, derandomize=not FUZZ,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(args=targeted_lines())
def test_sweeps_swarm_sizes_and_dry_runs_fail_cleanly(args, capsys, tmp_path_factory):
    """Sweep outputs, swarm sizes (none here is small enough to start), ``fly --dry-run``:
    exit 0, or 2 (130 when interrupted after 1 s) with one line."""
    args = _materialize(args, tmp_path_factory.mktemp("t"))
    if args[0] == "swarm":
        args.append("--quiet")
    _fails_cleanly(args, capsys, 1.0)


@pytest.mark.slow
@settings(max_examples=FUZZ or 25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(extra=st.lists(st.tuples(st.sampled_from(["--id", "--endpoint", "--connect", "--rate",
                                                 "--start-at", "--max-steps", "--join-after",
                                                 "--join-at", "--key", "--log-dir",
                                                 "--zenoh-config", "--halt-at", "--join-due"]),
                                st.one_of(st.sampled_from(JUNK), st.text(max_size=6))),
                      max_size=3))
def test_robot_command_lines_fail_cleanly(extra):
    """``polyform robot`` in its own process (it ends with ``os._exit``): exit 2 with one line
    for bad input, or 3 once it gives up waiting for neighbours that never come."""
    args = ["robot", "triangle-7", "--swarm", f"fuzz{os.getpid()}", "--id", "0",
            "--wait-timeout", "1"]
    for opt, value in extra:
        args += [opt, value]
    with tempfile.TemporaryDirectory() as d:
        p = subprocess.run([sys.executable, "-m", "polyformation", *args], cwd=d,
                           capture_output=True, text=True, timeout=60)
    assert "Traceback" not in p.stderr, (args, p.stderr)
    assert p.returncode in (2, 3), (args, p.returncode, p.stderr)
    if p.returncode == 2:
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("polyform: "), (args, p.stderr)


def test_ctrl_c_inside_a_cflib_send_leaves_the_link_usable_for_the_landing():
    """cflib's ``send_packet`` takes a lock that only its last line lets go of: a Ctrl-C
    inside it would leave the lock held, and the emergency landing's next setpoint would wait
    for it forever. The interrupt comes once the setpoints are sent, and the landing's
    setpoints and the stop still go out."""
    import threading

    import numpy as np

    pytest.importorskip("cflib")
    from polyformation.interrupts import held_while_compiling
    from polyformation.runtime.cflib_body import CflibBody

    body = CflibBody([f"radio://0/80/2M/E7E7E7E70{i}" for i in range(3)], dry_run=True)
    link = body.links[1]
    send = link.send_packet

    def interrupted_send(pk):  # Ctrl-C pressed while cflib holds its send lock
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
        send(pk)

    link.send_packet = interrupted_send
    pos, vel = np.zeros((3, 3)), np.zeros((3, 3))
    with pytest.raises(KeyboardInterrupt):
        with held_while_compiling(signal.SIGINT):
            body._setpoint(0.0, pos, vel, "formation")
            time.sleep(5.0)
    link.send_packet = send
    sent = len(link.packets)
    landing = threading.Thread(target=lambda: (body._setpoint(0.1, pos, vel, "land"),
                                               body.stop()), daemon=True)
    landing.start()
    landing.join(5.0)
    assert not landing.is_alive(), "the landing's setpoints wait for a lock the interrupt kept"
    assert len(link.packets) == sent + 3  # a setpoint, the stop and its notice
