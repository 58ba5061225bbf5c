"""polyform animate (GIF, MP4) and polyform view (the page's content; the browser test is in
test_viewer_browser.py)."""

import json
import re

import numpy as np
import pytest
from PIL import Image

from polyformation.cli import main
from polyformation.viz.animate import frame_indices, view_boxes
from polyformation.viz.view import viewer_data


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "triangle-7", "--out", str(out), "--quiet"]) == 0
    return out


def test_gif_from_run_dir(run_dir, tmp_path, capsys):
    f = tmp_path / "tri.gif"
    assert main(["animate", str(run_dir), "--out", str(f), "--fps", "8", "--duration", "2",
                 "--size", "240"]) == 0
    im = Image.open(f)
    assert im.format == "GIF" and im.size == (240, 240) and im.n_frames == 16
    im.seek(0)
    first = np.asarray(im.convert("RGB"))
    im.seek(15)
    last = np.asarray(im.convert("RGB"))
    assert (first != last).any()
    # the vertex robots' red survives the shared palette
    assert ((last[..., 0] > 180) & (last[..., 1] < 80) & (last[..., 2] < 80)).any()


def test_mp4_from_scenario(tmp_path, capsys):
    f = tmp_path / "tri.mp4"
    assert main(["animate", "triangle-7", "--out", str(f), "--duration", "1", "--quiet"]) == 0
    data = f.read_bytes()
    assert data[4:8] == b"ftyp" and len(data) > 5_000


@pytest.mark.parametrize("args,fragment", [
    (["--out", "x.avi"], "must end in .gif or .mp4"),
    (["--out", "x.gif", "--fps", "0"], "--fps"),
    (["--out", "x.gif", "--duration", "-1"], "--duration"),
])
def test_animate_bad_input(run_dir, capsys, args, fragment):
    rc = main(["animate", str(run_dir)] + args)
    out, err = capsys.readouterr()
    assert rc == 2 and fragment in err and len(err.strip().splitlines()) == 1


def test_animate_not_a_run_folder(tmp_path, capsys):
    rc = main(["animate", str(tmp_path), "--out", str(tmp_path / "a.gif")])
    out, err = capsys.readouterr()
    assert rc == 2 and "not a run folder" in err


def test_frames_evenly_in_time():
    t = np.concatenate([np.linspace(0, 10, 1000), np.linspace(10.5, 1000, 200)])
    idx = frame_indices(t, 50)
    gaps = np.diff(t[idx])
    assert idx[0] == 0 and idx[-1] == t.size - 1
    assert gaps.max() < 2.2 * (1000 / 49)


def test_view_boxes_hold_every_robot():
    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(size=(100, 30, 2)) * 5, axis=0)
    target = rng.normal(size=(4, 2))
    boxes = view_boxes(pos, target)
    for q, (cx, cy, h) in zip(pos, boxes):
        assert np.all(np.abs(q[:, 0] - cx) <= h + 1e-9) and np.all(np.abs(q[:, 1] - cy) <= h + 1e-9)


def test_view_page_is_self_contained(run_dir, tmp_path, capsys):
    f = tmp_path / "v.html"
    assert main(["view", str(run_dir), "--out", str(f), "--max-frames", "80"]) == 0
    page = f.read_text()
    assert not re.search(r"(src|href)\s*=\s*[\"']?https?:", page)
    assert "<script src" not in page
    data = json.loads(re.search(r'<script id="data" type="application/json">(.*?)</script>',
                                page, re.S).group(1))
    assert len(data["t"]) == 80 and data["roles"].count("vertex") == 2
    assert data["roles"][0] == "anchor"


def test_viewer_data_roles_and_info():
    from polyformation.sim.simulation import run_scenario

    d = viewer_data(run_scenario("hexagon-120", skip_estimation=True), max_frames=20)
    assert d["roles"][1] == "anchor" and d["roles"][21] == "vertex"
    assert d["info"][21].startswith("vertex robot s_1; estimates chain 0 (20 robots)")
    assert d["info"][0].startswith("robot in chain 5")


def _no_object_arrays(npz_path):
    with np.load(npz_path, allow_pickle=False) as z:
        for k in z.files:
            assert z[k].dtype != object, k


def test_a_mission_folder_opens_in_view_and_animate_with_its_crashed_robot_marked(tmp_path,
                                                                                 capsys):
    d = tmp_path / "m"
    assert main(["run", "triangle-7", "--crash", "3@100", "--out", str(d), "--quiet"]) == 0
    _no_object_arrays(d / "mission.npz")
    page = tmp_path / "m.html"
    assert main(["view", str(d), "--out", str(page), "--max-frames", "60"]) == 0
    data = json.loads(re.search(r'<script id="data" type="application/json">(.*?)</script>',
                                page.read_text(), re.S).group(1))
    assert len(data["rings"]) >= 2  # the ring before the crash and after the repair
    assert data["rings"][data["ring_of"][0]]["roles"][3] == "robot"
    assert data["rings"][data["ring_of"][-1]]["roles"][3] == "out"
    assert data["gone"][-1] == [3] and data["gone"][0] == []
    # robot 3 is drawn where it was last seen, not dropped
    assert data["pos"][-1][6] is not None
    assert main(["animate", str(d), "--out", str(tmp_path / "m.gif"), "--fps", "4",
                 "--duration", "1", "--size", "200", "--quiet"]) == 0


def test_animation_frames_have_axes_in_metres():
    from polyformation.sim.simulation import run_scenario
    from polyformation.viz.animate import render_frames

    (frame,) = list(render_frames(run_scenario("triangle-7"), 1, size_px=300))
    # the left margin holds the y axis' tick labels and label: dark pixels in many columns
    # left of the plot box (a bare frame has one dark column there, the box's edge)
    # (below the title line)
    dark_columns = (frame[40:270, :28] < 100).all(axis=-1).any(axis=0)
    assert dark_columns.sum() >= 5


def test_figures_read_at_a_glance():
    from polyformation.runtime.flight import fly
    from polyformation.sim.simulation import run_scenario
    from polyformation.viz.flight import plot_flight
    from polyformation.viz.plotting import plot_estimates, plot_snapshots

    res = run_scenario("triangle-7")
    # snapshots can share one scale
    axes = plot_snapshots(res, same_scale=True).axes
    widths = {round(ax.get_xlim()[1] - ax.get_xlim()[0], 9) for ax in axes}
    heights = {round(ax.get_ylim()[1] - ax.get_ylim()[0], 9) for ax in axes}
    assert len(widths) == 1 and widths == heights
    assert len({round(ax.get_xlim()[1] - ax.get_xlim()[0], 9)
                for ax in plot_snapshots(res).axes}) > 1
    # the legend of estimates.png sits beside the curves, not on them
    fig = plot_estimates(res)
    fig.canvas.draw()
    ax = fig.axes[0]
    box = ax.get_legend().get_window_extent()
    assert box.x0 >= ax.get_window_extent().x1
    # flight.png names each drone's colour, the same in every panel
    fig = plot_flight(fly("crazyflie-7"))
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert labels[:2] == ["drone 0 (anchor)", "drone 1"] and len(labels) == 7
    paths = [ln.get_color() for ln in fig.axes[0].get_lines()[:14:2]]
    assert paths == [ln.get_color() for ln in fig.axes[1].get_lines()[:7]]
