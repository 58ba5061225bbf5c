"""polyform compare: the laws side by side."""

import json

import numpy as np
import pytest

from polyformation.cli import main
from polyformation.io.scenario import load_scenario
from polyformation.model import laws
from polyformation.studies.compare import compare, final_places


def test_final_places_are_the_polygon_with_even_edges():
    sc = load_scenario("triangle-7")
    p = final_places(sc)
    ring, r = sc.ring(), sc.desired_r_star()
    assert np.allclose(p[ring.anchor], sc.initial_positions()[ring.anchor])
    s = list(ring.vertices)
    for j in range(ring.m):
        assert np.allclose(p[s[j]] - p[s[(j + 1) % ring.m]], r[j])
    assert np.allclose(p[1], (p[0] + p[2]) / 2)  # robot 1 halfway along its edge


def test_consensus_law_direct():
    q, qp, qn, d, dp, dn = np.random.default_rng(2).normal(size=(6, 4, 2))
    want = 0.3 * ((qp - q) - (dp - d) + (qn - q) - (dn - d))
    np.testing.assert_allclose(laws.displacement_consensus_law(q, qp, qn, d, dp, dn, 0.3), want,
                               atol=1e-14)


def test_rows_on_triangle():
    out = compare("triangle-7", max_speed=1.0, skip_estimation=True)
    sc = load_scenario("triangle-7")
    bound = np.linalg.norm(sc.initial_positions() - final_places(sc), axis=1).max()
    assert out["bound_time_s"] == pytest.approx(bound)
    rows = {r["law"]: r for r in out["rows"]}
    assert [r["law"] for r in out["rows"]] == ["consensus", "paper", "fast", "cascade"]
    assert not rows["consensus"]["local"]
    assert rows["paper"]["local"] and rows["fast"]["local"] and rows["cascade"]["local"]
    for r in rows.values():
        assert r["converged_step"] is not None and r["final_vertex_error"] < 1e-3
        assert r["max_speed_m_s"] <= 1.0 + 1e-9
        # no law beats the travel-time bound
        assert r["converged_time_s"] >= out["bound_time_s"] - 1e-9
    assert rows["fast"]["converged_step"] < rows["paper"]["converged_step"]
    assert rows["cascade"]["converged_step"] < rows["paper"]["converged_step"]


def test_cli_compare(tmp_path, capsys):
    assert main(["compare", "triangle-7", "--skip-estimation", "--json", "--out",
                 str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"bound_time_s", "rows"}
    for r in out["rows"]:
        assert set(r) >= {"law", "local", "converged_step", "converged_time_s",
                          "peak_excursion_m", "final_vertex_error", "max_speed_m_s"}
    assert {p.name for p in tmp_path.iterdir()} == {"compare.json", "compare.md",
                                                    "compare.png"}
    assert main(["compare", "triangle-7", "--max-speed", "-1"]) == 2
    assert "--max-speed must be" in capsys.readouterr().err
