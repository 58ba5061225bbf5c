"""Missions with the safety filter (``robot.safety``, ``run_mission(safety=...)``): the radius
is kept at every instant from a dense start where the paper's law alone collides, the counts
stay exact, the walls hold, both NumPy executors agree to the bit, and a filter that never has
to act changes nothing."""

import numpy as np
import pytest

from polyformation.io.scenario import EstimationConfig, FormationConfig
from polyformation.model.barrier import Safety, sensing_radius
from polyformation.model.perturb import Crash, Perturbations
from polyformation.model.ring import Ring, r_star_from_polygon
from polyformation.model.shapes import shape_polygon
from polyformation.sim import fused
from polyformation.sim.mission import run_mission
from test_barrier import _dense_start

RING = Ring(12, (0, 3, 6, 9))
R_STAR = r_star_from_polygon(shape_polygon("regular:4", 1.5))
DT, VMAX, R = 0.05, 1.0, 0.25
SAFETY = Safety(R, sensing_radius(R, VMAX, DT) + 0.05)
FORM = FormationConfig(alpha=2.0, dt=DT, max_steps=3000)
FAST_COUNT = EstimationConfig(alpha=0.5, dt=0.01)


def _dense(seed, n=12, spread=1.0, gap=0.3):
    return _dense_start(np.random.default_rng(seed), n, gap, spread)


def _closest(res):
    pos = res.positions[:, 0]
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    return float((d + np.eye(pos.shape[1]) * 1e9).min())


def _run(q0, safety, **kw):
    kw.setdefault("counts", RING.chain_sizes)
    kw.setdefault("perturbations", Perturbations(max_speed=VMAX))
    return run_mission(RING, R_STAR, q0, formation=FORM, safety=safety, record_every=1, **kw)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_dense_start_forms_without_breaking_the_radius(seed):
    q0 = _dense(seed)
    bare = _run(q0, None)
    assert _closest(bare) < R  # the paper's law alone brings robots closer than R
    res = _run(q0, SAFETY)
    assert res.backend == "numpy" and _closest(res) >= R * (1 - 1e-8)
    assert res.safety["closest"][0] == pytest.approx(_closest(res))
    assert res.safety["acted"] > 0 and res.safety["blocked"] == 0
    assert res.final_error < FORM.tolerance
    per = _run(q0, SAFETY, per_robot=True)
    assert np.array_equal(per.positions, res.positions) and per.safety == res.safety
    assert res.safety["held_up"] == 0  # formed: nobody is held up at the end


def test_robots_held_up_at_the_end_are_reported():
    """A run cut short while the filter holds robots up says how many (a jam is reported)."""
    form = FormationConfig(alpha=2.0, dt=DT, max_steps=10)
    res = run_mission(RING, R_STAR, _dense(0), formation=form, safety=SAFETY,
                      counts=RING.chain_sizes, perturbations=Perturbations(max_speed=VMAX))
    assert res.final_error > form.tolerance and res.safety["held_up"] == 2
    assert res.summary()["safety"]["held_up"] == 2


def test_counts_stay_exact_with_the_filter_on():
    """The filter leaves the robots of a chain being counted alone (the counts rest on the
    estimation law's exact motion): the counts are exact, and once every robot knows its
    chain is counted no pair comes closer than the radius, or than it already was."""
    res = _run(_dense(2), SAFETY, counts=None, estimation=FAST_COUNT)
    got = sorted((tuple(e["chain"]), e["estimate"]) for e in res.estimates)
    assert got == [((0, 3), 3), ((3, 6), 3), ((6, 9), 3), ((9, 0), 3)]
    settled = res.formation_start + RING.n  # the counted versions have reached every robot
    pos = res.positions[res.record_steps >= settled, 0]
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1) + np.eye(12) * 1e9
    start = np.minimum(d[0], R)
    assert (d >= start[None] * (1 - 1e-8)).all()
    assert res.safety["closest"][0] == pytest.approx(_closest(res))


def test_a_filter_that_never_has_to_act_changes_nothing():
    formed = _run(_dense(3), None).q[0]  # robots on the square, 0.5 m apart
    q0 = formed + np.random.default_rng(3).normal(0, 0.01, formed.shape)
    res, bare = _run(q0, Safety(0.05, 0.2)), _run(q0, None)
    assert res.safety["acted"] == 0 and bare.safety is None
    assert np.array_equal(res.positions, bare.positions)


def test_the_walls_hold_when_the_polygon_does_not_fit():
    arena = (-1.2, 1.2, -1.2, 1.2)  # the 1.5 m square's corners lie outside, with the radius
    res = _run(_dense(4, spread=0.9), Safety(R, SAFETY.sensing, arena=arena))
    pos = res.positions[:, 0]
    keep = R
    assert (pos[..., 0] >= arena[0] + keep - 1e-9).all()
    assert (pos[..., 0] <= arena[1] - keep + 1e-9).all()
    assert (pos[..., 1] >= arena[2] + keep - 1e-9).all()
    assert (pos[..., 1] <= arena[3] - keep + 1e-9).all()
    assert _closest(res) >= R * (1 - 1e-8)


@pytest.mark.skipif(not fused.available(), reason="the compiled backend needs numba")
@pytest.mark.parametrize("case", ["dense", "walls", "counting", "crash"])
def test_the_compiled_backend_runs_the_filter_as_numpy_does_to_the_bit(case):
    """The mission kernel's filter (``sim.fused_robot._guard``, the same ``guard_one``) gives
    the NumPy backend's trajectory, counts and filter figures exactly."""
    kw, safety = {}, SAFETY
    if case == "walls":
        safety = Safety(R, SAFETY.sensing, arena=(-1.2, 1.2, -1.2, 1.2))
    if case == "counting":
        kw = {"counts": None, "estimation": FAST_COUNT}
    runs = []
    for backend in ("numpy", "fused"):
        if case == "crash":
            kw = {"perturbations": Perturbations(max_speed=VMAX,
                                                 crashes=(Crash(4, 30),))}
        runs.append(_run(_dense(1), safety, backend=backend, **kw))
    ref, got = runs
    assert (ref.backend, got.backend) == ("numpy", "fused")
    assert ref.safety["acted"] > 0
    assert np.array_equal(ref.positions, got.positions, equal_nan=True)
    assert got.safety == ref.safety and got.estimates == ref.estimates
    assert got.converged == ref.converged


SCENARIO = """name = "dense-12"
robots = 12
vertices = [0, 3, 6, 9]
shape = "regular:4"
radius = 1.06
[formation]
alpha = 2.0
dt = 0.05
[initial]
positions = {positions}
"""


def _cli(capsys, *args):
    from polyformation.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def test_polyform_run_with_the_safety_radius_keeps_it_and_says_so(tmp_path, capsys):
    import json

    path = tmp_path / "dense.toml"
    path.write_text(SCENARIO.format(positions=_dense(0).round(6).tolist()))
    rc, out, err = _cli(capsys, "run", path, "--skip-estimation", "--max-speed", 1.0,
                        "--safety-radius", R, "--json", "--quiet")
    assert rc == 0, err
    s = json.loads(out)
    assert s["kind"] == "mission" and s["backend"]["formation"] == "numpy"
    assert s["safety"]["radius"] == R and s["safety"]["closest"] >= R * (1 - 1e-8)
    assert s["safety"]["sensing"] == pytest.approx(R + 2 * 1.0 * DT)
    assert s["final_vertex_error"] < 1e-3
    rc, out, err = _cli(capsys, "run", path, "--skip-estimation", "--max-speed", 1.0,
                        "--safety-radius", R, "--quiet")
    assert rc == 0 and "safety filter: radius 0.25 m" in out and "closest pair" in out
    # refused, one line each: no speed limit; a sensing radius under the least it needs
    rc, out, err = _cli(capsys, "run", path, "--safety-radius", R, "--quiet")
    assert rc == 2 and "speed limit" in err and len(err.strip().splitlines()) == 1
    rc, out, err = _cli(capsys, "run", path, "--max-speed", 1.0, "--safety-radius", R,
                        "--sensing-radius", 0.3, "--quiet")
    assert rc == 2 and "under 0.35 m" in err and len(err.strip().splitlines()) == 1
    if fused.available():  # the compiled backend runs it too, and says so
        rc, out, err = _cli(capsys, "run", path, "--skip-estimation", "--max-speed", 1.0,
                            "--safety-radius", R, "--backend", "fused", "--json", "--quiet")
        f = json.loads(out)
        assert rc == 0 and f["backend"]["formation"] == "fused"
        assert f["safety"] == s["safety"]


def test_swarm_refuses_a_scenario_with_the_filter_and_compare_runs_it(tmp_path, capsys):
    """Robot processes do not run the filter yet: swarm refuses with one line naming
    [safety], and fly refuses the speed limit's [perturbations] (it flies [safety] alone:
    tests/test_flight_safety.py); compare runs the robot program's laws with the filter."""
    path = tmp_path / "dense.toml"
    path.write_text(SCENARIO.format(positions=_dense(0).round(6).tolist())
                    + "[perturbations]\nmax_speed = 1.0\n[safety]\nradius = 0.25\n")
    for cmd, word in (("fly", "perturbations"), ("swarm", "[safety]")):
        rc, out, err = _cli(capsys, cmd, path)
        assert rc == 2 and word in err and len(err.strip().splitlines()) == 1, (cmd, err)
    rc, out, err = _cli(capsys, "compare", path, "--skip-estimation", "--json", "--quiet")
    s = __import__("json").loads(out)
    assert rc == 0 and s["safety"]["radius"] == R
    rows = {r["law"]: r for r in s["rows"]}
    assert rows["consensus"]["filtered"] is False and rows["consensus"]["closest_m"] < R
    for law in ("paper", "fast"):
        assert rows[law]["filtered"] and rows[law]["closest_m"] >= R * (1 - 1e-8), law
    assert rows["paper"]["final_vertex_error"] < 1e-3 and rows["paper"]["held_up"] == 0
    # the fast law's momentum jams two robots here: reported, not hidden
    fast = rows["fast"]
    assert (fast["final_vertex_error"] < 1e-3) != (fast["held_up"] > 0)
