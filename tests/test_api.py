"""The Python API: run(), the result object, save() / load() round trip."""

import dataclasses

import numpy as np
import pytest

import polyformation as pf
from polyformation.errors import InputError


@pytest.fixture(scope="module")
def tri():
    return pf.run("triangle-7")


def test_result_arrays(tri):
    n = 7
    T = tri.time.size
    assert tri.positions.shape == (T, n, 2) and tri.velocities.shape == (T, n, 2)
    assert np.all(np.diff(tri.time) > 0)
    assert set(tri.phase) == {"estimation", "formation"}
    assert tri.vertex_errors.shape == (tri.formation.steps + 1, 3)
    assert tri.estimates.shape[1] == 3
    np.testing.assert_allclose(tri.estimates[-1], [2, 3, 2], atol=0.25)


def test_run_accepts_dict_toml_and_scenario(tmp_path):
    d = {"robots": 9, "vertices": "auto", "shape": "regular:3", "radius": 2.0,
         "formation": {"max_steps": 800, "alpha": 0.3, "dt": 0.2}}
    a = pf.run(d)
    assert a.summary()["vertices"] == [0, 3, 6]
    f = tmp_path / "s.toml"
    f.write_text('robots = 9\nvertices = "auto"\nshape = "regular:3"\nradius = 2.0\n'
                 "[formation]\nmax_steps = 800\nalpha = 0.3\ndt = 0.2\n")
    b = pf.run(str(f))
    assert a.summary() == dict(b.summary(), scenario=None)
    c = pf.run(pf.load_scenario(str(f)))
    np.testing.assert_array_equal(b.positions, c.positions)


def test_save_load_round_trips_exactly(tri, tmp_path):
    tri.save(tmp_path, figures=False)
    back = pf.load(tmp_path)
    assert back.summary() == tri.summary()
    for phase in ("estimation", "formation"):
        a, b = getattr(tri, phase), getattr(back, phase)
        for f in dataclasses.fields(a):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if isinstance(va, np.ndarray):
                assert va.dtype == vb.dtype and va.shape == vb.shape, f.name
                np.testing.assert_array_equal(va, vb, err_msg=f.name)
            else:
                assert va == vb and type(va) is type(vb), f.name
    np.testing.assert_array_equal(back.r_star, tri.r_star)
    assert back.ring == tri.ring
    assert [c.spectral_radius for c in back.checks] == [c.spectral_radius for c in tri.checks]


def test_save_load_shape_scenario_and_skipped_estimation(tmp_path):
    res = pf.run({"robots": 10, "vertices": "auto", "shape": "star:5", "radius": 3.0,
                  "formation": {"max_steps": 300}}, skip_estimation=True)
    res.save(tmp_path, figures=False)
    back = pf.load(tmp_path)
    assert back.estimation is None and back.summary() == res.summary()
    np.testing.assert_array_equal(back.r_star, res.r_star)


def test_load_refuses_a_non_run_folder(tmp_path):
    with pytest.raises(InputError, match="not a run folder"):
        pf.load(tmp_path)


def test_to_pandas(tri):
    df = tri.to_pandas()
    assert len(df) == tri.time.size * 7
    assert set(df["role"]) == {"anchor", "vertex", "robot"}
    last = df[df["time"] == df["time"].max()].sort_values("robot")
    np.testing.assert_array_equal(last[["x", "y"]].to_numpy(), tri.positions[-1])


def test_plot_returns_a_figure(tri):
    fig = tri.plot()
    assert len(fig.axes) == 4


def test_every_kind_of_result_has_the_one_summary_schema(tmp_path):
    """A run, a mission, a swarm (in threads) and a flight: the same core keys, meaning the
    same thing, under their kind; the command's printer takes each."""
    import contextlib
    import io

    from polyformation.cli.printing import print_result
    from polyformation.io.summary import CORE, Result, check_summary
    from polyformation.runtime.flight import fly
    from polyformation.runtime.launcher import parse_fault, run_swarm
    from polyformation.sim.simulation import run_scenario

    results = {"run": run_scenario("triangle-7"),
               "mission": run_scenario("triangle-7", perturbations={
                   "crashes": [{"robot": 3, "step": 150}]}),
               "swarm": run_swarm("triangle-7", transport="loopback",
                                  faults=[parse_fault("kill", "3@150")]),
               "flight": fly("crazyflie-7")}
    cores = {}
    for kind, res in results.items():
        assert isinstance(res, Result), kind
        s = check_summary(res.summary())
        assert s["kind"] == kind and list(s)[:len(CORE)] == list(CORE), kind
        cores[kind] = s
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            print_result(res, s, "triangle-7")
        assert "final vertex error" in text.getvalue(), kind
    # the same scenario, the same meaning: the crash and the kill leave the same ring
    m, w = cores["mission"], cores["swarm"]
    for key in ("robots", "vertices", "estimation_strategy", "formation_law", "formation_gains"):
        assert m[key] == w[key], key
    assert cores["run"]["estimation_steps"] == w["estimation_steps"] == 65
    assert w["backend"] == {"estimation": "robot-threads", "formation": "robot-threads"}
    assert cores["flight"]["estimation_strategy"] == cores["run"]["estimation_strategy"]
