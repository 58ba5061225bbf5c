"""Shapes, polygon files, automatic vertex robots and degenerate polygons."""

import json

import numpy as np
import pytest

from polyformation.cli import main
from polyformation.errors import InputError
from polyformation.model.shapes import (
    auto_vertices,
    check_polygon,
    load_polygon_file,
    shape_polygon,
)


def test_regular_polygon_is_regular():
    p = shape_polygon("regular:6", radius=2.5)
    assert p.shape == (6, 2)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 2.5)
    edges = np.linalg.norm(p - np.roll(p, -1, 0), axis=1)
    np.testing.assert_allclose(edges, 2.5)  # hexagon side = radius
    (ax, ay), (bx, by) = p[1] - p[0], p[2] - p[1]
    cross = ax * by - ay * bx
    assert cross > 0  # counter-clockwise


def test_star_alternates_radii():
    p = shape_polygon("star:5", radius=1.0)
    r = np.linalg.norm(p, axis=1)
    np.testing.assert_allclose(r[::2], 1.0)
    np.testing.assert_allclose(r[1::2], np.cos(2 * np.pi / 5) / np.cos(np.pi / 5))
    q = shape_polygon("star:4:0.3", radius=2.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1)[1::2], 0.6)


@pytest.mark.parametrize("spec", ["regular", "regular:2", "circle:5", "star:x", "star:5:1.5",
                                  "regular:5:1"])
def test_bad_shapes(spec):
    with pytest.raises(InputError):
        shape_polygon(spec)


def test_auto_vertices_proportional_to_edge_length():
    rect = [[0, 0], [6, 0], [6, 2], [0, 2]]
    v = auto_vertices(16, rect)
    sizes = np.diff(v + [16])
    assert sizes.tolist() == [6, 2, 6, 2]
    # every edge gets at least one robot, and the total is exact
    v = auto_vertices(5, [[0, 0], [100, 0], [100, 1], [0, 1], [-1, 0.5]])
    assert len(v) == 5 and v == [0, 1, 2, 3, 4]
    with pytest.raises(InputError, match="too few"):
        auto_vertices(3, rect)


@pytest.mark.parametrize("poly,fragment", [
    ([[0, 0], [1, 1]], "at least 3"),
    ([[0, 0], [1, 0], [1, 0], [0, 1]], "repeated"),
    ([[0, 0], [1, 0], [2, 0], [1, 1]], "collinear"),
    ([[0, 0], [1, 0], [0, 1], [0, 0]], "repeated"),
    ([[0, 0], [1, float("nan")], [0, 1]], "finite"),
])
def test_degenerate_polygons(poly, fragment):
    with pytest.raises(InputError, match=fragment):
        check_polygon(poly)


def test_polygon_files(tmp_path):
    c = tmp_path / "p.csv"
    c.write_text("# a kite\n0,0\n2,-1\n4,0\n2,3\n")
    j = tmp_path / "p.json"
    j.write_text(json.dumps([[0, 0], [2, -1], [4, 0], [2, 3]]))
    np.testing.assert_array_equal(load_polygon_file(c), load_polygon_file(j))
    (tmp_path / "bad.json").write_text("{oops")
    with pytest.raises(InputError, match="invalid JSON"):
        load_polygon_file(tmp_path / "bad.json")
    (tmp_path / "bad.csv").write_text("1,2,3\n")
    with pytest.raises(InputError, match="expected 'x,y'"):
        load_polygon_file(tmp_path / "bad.csv")


def test_cli_shape_without_scenario(capsys):
    import json as _json
    rc = main(["run", "--shape", "regular:5", "--radius", "3", "--robots", "15", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    d = _json.loads(out)
    assert d["vertices"] == [0, 3, 6, 9, 12]
    assert [c["estimate"] for c in d["chains"]] == [3] * 5
    assert d["final_vertex_error"] < 1e-6


def test_cli_polygon_file_and_errors(tmp_path, capsys):
    f = tmp_path / "tri.csv"
    f.write_text("0,0\n3,0\n0,4\n")
    rc = main(["run", "--polygon", str(f), "--robots", "12", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert json.loads(out)["vertices"] == [0, 3, 8]  # edges 3, 5, 4 of 12 robots
    rc = main(["run", "--shape", "regular:5", "--robots", "4"])
    out, err = capsys.readouterr()
    assert rc == 2 and "too few" in err and len(err.strip().splitlines()) == 1
    rc = main(["run"])
    out, err = capsys.readouterr()
    assert rc == 2 and "SCENARIO" in err
