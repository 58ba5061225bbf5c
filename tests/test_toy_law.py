"""A formation law written outside the package, registered as a plugin, runs on every
executor without a change to the package: the phase engine, the mission engine's NumPy,
per-robot and compiled backends, the compiled robot, a kinematic flight and robot processes."""

import importlib
import os
import pathlib
import sys

import numpy as np
import pytest

from polyformation.io.scenario import load_scenario
from polyformation.model.formation_laws import FORMATION_LAWS
from polyformation.model.registry import PLUGINS_ENV
from polyformation.sim.simulation import run_scenario

#: The example plugin (examples/plugins): a law the package does not have, the midpoint without
#: the neighbours' velocities fed forward, and a vertex robot that tracks its offset with half
#: the gain.
PLUGIN = pathlib.Path(__file__).parent.parent / "examples" / "plugins" / "midpoint_only_law.py"
MODULE, LAW = PLUGIN.stem, "midpoint-only"


@pytest.fixture()
def toy_law(tmp_path, monkeypatch):
    (tmp_path / f"{MODULE}.py").write_text(PLUGIN.read_text())
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path)] + sys.path))
    monkeypatch.setenv(PLUGINS_ENV, MODULE)
    sys.modules.pop(MODULE, None)
    importlib.import_module(MODULE)
    yield FORMATION_LAWS.get(LAW)
    FORMATION_LAWS.unregister(LAW)
    sys.modules.pop(MODULE, None)


def _scenario(**perturbations):
    sc = load_scenario("triangle-7").replace(formation={"law": LAW, "max_steps": 3000})
    return sc.replace(perturbations=perturbations) if perturbations else sc


def _direct(sc, counts, steps):
    """The toy law stepped by hand over the whole ring (the counts given), for comparison."""
    ring, f = sc.ring(), sc.formation
    q = sc.initial_positions().copy()
    v = np.zeros_like(q)
    ls = {int(s): np.asarray(sc.desired_r_star()[(j - 1) % ring.m]) / counts[(j - 1) % ring.m]
          for j, s in enumerate(ring.vertices)}
    for _ in range(steps):
        new = np.empty_like(q)
        for i in range(ring.n):
            qp, qs = q[(i - 1) % ring.n], q[(i + 1) % ring.n]
            if i == ring.anchor:
                new[i] = 0.0
            elif i in ls:
                new[i] = 0.5 * f.alpha * ((qp - q[i]) - ls[i])
            else:
                new[i] = 0.5 * f.alpha * ((qp + qs) - 2.0 * q[i])
        q, v = q + f.dt * v, new
    return q


def test_the_toy_law_is_registered_and_refused_unknown_laws_name_it(toy_law):
    assert LAW in FORMATION_LAWS.names()
    with pytest.raises(Exception, match="choose from paper, fast, cascade, midpoint-only"):
        load_scenario("triangle-7").replace(formation={"law": "nope"})


def test_the_phase_engine_runs_the_toy_law_as_written(toy_law):
    sc = _scenario()
    res = run_scenario(sc, skip_estimation=True, record_every=1)
    s = res.summary()
    assert s["formation_law"] == LAW and s["backend"]["formation"] == "numpy"
    assert s["formation_converged_step"] is not None and s["final_vertex_error"] < 1e-3
    counts = sc.ring().chain_sizes
    np.testing.assert_allclose(res.formation.positions[200], _direct(sc, counts, 200),
                               rtol=0, atol=1e-12)
    from polyformation.sim import fused

    if fused.available():  # the phase engine's compiled backend: the law's cfuncs, bit-equal
        comp = run_scenario(sc, skip_estimation=True, record_every=1, backend="fused")
        assert comp.summary()["backend"]["formation"] == "fused"
        np.testing.assert_array_equal(comp.formation.positions, res.formation.positions)


def test_every_mission_backend_runs_the_toy_law_alike(toy_law):
    sc = _scenario(max_speed=0.5)  # a mission (the speed limit draws no random number)
    runs = {b: run_scenario(sc, backend=b, record_every=1)
            for b in ("numpy", "per_robot", "fused")}
    ref = runs["numpy"]
    assert ref.summary()["formation_law"] == LAW and ref.converged[0] > 0
    assert ref.max_error[-1, 0] < 1e-3
    for name, res in runs.items():
        assert res.summary()["backend"] == {"estimation": name, "formation": name}
        np.testing.assert_allclose(res.positions, ref.positions, rtol=0, atol=1e-12,
                                   err_msg=name)
        assert res.steps == ref.steps and list(res.converged) == list(ref.converged)


def test_the_compiled_robot_equals_the_program_under_the_toy_law(toy_law):
    from polyformation.robot.compiled import FastRobot, available
    from polyformation.robot.program import Params, Robot

    if not available():
        pytest.skip("numba is not installed")
    p = Params.make(delta_e=0.1, dt=0.2, alpha_f=0.3, law_f=LAW)
    for role in ({"vertex": False}, {"vertex": True, "count": 3, "r_star_upstream": (1.0, 2.0)}):
        slow, fast = Robot(p, counting=False, **role), FastRobot(p, counting=False, **role)
        rng = np.random.default_rng(4)
        for k in range(40):
            q, qp, qs = rng.uniform(-2, 2, (3, 2))
            a = slow.step(k, None, q=q, q_pred=qp, q_succ=qs)
            b = fast.step(k, None, q=q, q_pred=qp, q_succ=qs)
            np.testing.assert_array_equal(a, b)
        assert np.any(a != 0.0)


def test_a_kinematic_flight_flies_the_toy_law(toy_law):
    from polyformation.runtime.flight import fly

    sc = load_scenario("crazyflie-7").replace(formation={"law": LAW, "max_steps": 3000})
    res = fly(sc, "kinematic", force=True)
    s = res.summary()
    assert s["formation_law"] == LAW and s["formation_converged_step"] is not None
    assert s["final_vertex_error"] < sc.formation.tolerance


@pytest.mark.slow
def test_robot_processes_run_the_toy_law_and_equal_the_simulation(toy_law):
    pytest.importorskip("zenoh")
    from polyformation.runtime.launcher import run_swarm

    sc = load_scenario("triangle-7").replace(formation={"law": LAW, "max_steps": 600})
    res = run_swarm(sc, timeout=240)
    ref = run_scenario(sc)
    a, b = res.summary(), ref.summary()
    assert a["formation_law"] == LAW == b["formation_law"]
    assert a["formation_converged_step"] == b["formation_converged_step"]
    np.testing.assert_allclose(res.result.formation.positions, ref.formation.positions,
                               rtol=0, atol=1e-12)


def test_the_command_loads_the_plugin_from_the_environment(toy_law):
    import json
    import subprocess

    def polyform(*args):
        return subprocess.run([sys.executable, "-m", "polyformation", *args],
                              capture_output=True, text=True, timeout=300, env=os.environ)

    done = polyform("run", "triangle-7", "--law", LAW, "--json", "-q")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["formation_law"] == LAW
    assert LAW in polyform("run", "--help").stdout  # the option's help lists it
    env_bad = dict(os.environ, POLYFORMATION_PLUGINS="no_such_plugin_module")
    bad = subprocess.run([sys.executable, "-m", "polyformation", "run", "triangle-7"],
                         capture_output=True, text=True, timeout=120, env=env_bad)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "polyform: error: cannot import the plugin 'no_such_plugin_module' named in "
        "$POLYFORMATION_PLUGINS: No module named 'no_such_plugin_module'"]
