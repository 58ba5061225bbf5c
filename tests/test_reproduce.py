"""`polyform reproduce --quick`: every figure, a claims table with measured values, the report."""

import json
import re
import struct

import pytest

from polyformation.cli import main
from polyformation.studies.reproduce import PARTS, build_report


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    rc = main(["reproduce", "--quick", "--out", str(out), "--quiet"])
    assert rc == 0
    return out


EXPECTED = ["fig3_estimates.png", "fig4_convergence.png", "fig5_sensitivity.png",
            "fig6_hexagon_snapshots.png", "fig7_hexagon_errors.png", "fig7b_hexagon_sigma2.png",
            "fig8_hexagon_speeds.png", "fig9_experiment.png", "stability.png"]


def png_size(data: bytes):
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.mark.parametrize("name", EXPECTED)
def test_every_figure_is_a_sensible_png(quick_run, name):
    data = (quick_run / name).read_bytes()
    w, h = png_size(data)
    assert 600 <= w <= 2500 and 300 <= h <= 1500
    assert len(data) > 20_000  # not blank


def test_claims_have_measured_values_and_verdicts(quick_run):
    d = json.loads((quick_run / "claims.json").read_text())
    claims = d["claims"]
    assert len(claims) >= 15
    ids = {c["id"] for c in claims}
    assert {"fig3-latest", "fig3-two-instant", "fig4-large", "fig5", "fig6", "thm1", "thm3",
            "thm5-proof", "exp-estimation", "exp-formation", "remark2"} <= ids
    for c in claims:
        assert c["verdict"] in ("agree", "differ", "partly")
        assert c["measured"] and c["value"] is not None and c["claim"] and c["source"]
        assert re.search(r"\d", c["measured"]), c  # a measured number, not prose


def test_measured_verdicts_match_what_we_know(quick_run):
    claims = {c["id"]: c for c in json.loads((quick_run / "claims.json").read_text())["claims"]}
    # the printed Theorem 4 misreads 20 robots as about 18.27
    assert abs(claims["fig3-two-instant"]["value"]["printed"]["final_value"] - 18.27) < 0.01
    assert claims["fig6"]["verdict"] == "differ"
    assert claims["thm5-proof"]["verdict"] == "differ"
    assert claims["thm1"]["verdict"] == "agree"
    assert claims["exp-estimation"]["verdict"] == "agree"


def test_report_links_every_figure(quick_run):
    md = (quick_run / "report.md").read_text()
    html = (quick_run / "report.html").read_text()
    for name in EXPECTED:
        assert f"]({name})" in md
    assert html.count("data:image/png;base64,") == len(EXPECTED)
    assert "http://" not in html and "https://" not in html and "<script src" not in html
    assert "Errata" in md and "18.27" in md


def test_build_report_parts_and_determinism():
    a = build_report(quick=True, parts=("experiment",))
    b = build_report(quick=True, parts=("experiment",))
    ca = [c for c in a.claims if c.id.startswith("exp")]
    cb = [c for c in b.claims if c.id.startswith("exp")]
    assert [c.measured for c in ca] == [c.measured for c in cb]
    assert set(PARTS) >= {"fig3", "fig4", "fig5", "hexagon", "experiment", "stability"}
