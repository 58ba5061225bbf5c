"""Animations of a run: GIF (Pillow) or MP4 (imageio-ffmpeg, optional extra ``video``).

Frames are sampled evenly in time from the recorded trajectory. Each frame shows the ring edges,
the robots, the vertex robots (red), the anchor (black star), the target polygon as a dashed
ghost, robots that left the ring as grey crosses where they were last seen, axes in metres,
and the time and phase. The view follows the swarm: the formation can sweep far from
its target before it settles.

Examples
--------
>>> from polyformation.sim.simulation import run_scenario
>>> res = run_scenario("triangle-7")
>>> frame_indices(res.time, 5).tolist()
[0, 196, 652, 1109, 1565]
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["frame_indices", "last_seen", "render_frames", "result_name", "write_animation", "view_boxes"]


def frame_indices(times: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` recorded frames evenly spaced in time (nearest recorded frame).

    Examples
    --------
    >>> frame_indices(np.array([0.0, 1.0, 2.0, 10.0]), 3).tolist()
    [0, 2, 3]
    """
    times = np.asarray(times, dtype=float)
    count = max(1, min(int(count), times.size))
    wanted = np.linspace(times[0], times[-1], count)
    idx = np.clip(np.searchsorted(times, wanted), 0, times.size - 1)
    prev = np.clip(idx - 1, 0, times.size - 1)
    closer = np.abs(times[prev] - wanted) < np.abs(times[idx] - wanted)
    return np.where(closer, prev, idx)


def view_boxes(positions: np.ndarray, target: np.ndarray, smooth: float = 0.25) -> np.ndarray:
    """A square view ``(cx, cy, half_width)`` per frame that holds the robots and the target,
    smoothed over frames (it widens at once and narrows gradually).

    Examples
    --------
    >>> pos = np.array([[[0, 0], [1, 1]], [[0, 0], [4, 4]]], float)
    >>> view_boxes(pos, np.zeros((3, 2))).round(2).tolist()
    [[0.5, 0.5, 0.55], [0.88, 0.88, 3.32]]
    """
    out = np.empty((positions.shape[0], 3))
    prev = None
    for k, q in enumerate(positions):
        pts = np.vstack([q, target])
        lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
        c = (lo + hi) / 2
        half = max(float((hi - lo).max()) / 2 * 1.1, 1e-6)
        box = np.array([c[0], c[1], half])
        if prev is not None:
            blend = prev + smooth * (box - prev)
            # never crop the swarm: grow the blended box until it holds the new one
            need = max(abs(box[0] - blend[0]) + box[2], abs(box[1] - blend[1]) + box[2])
            blend[2] = max(blend[2], need)
            box = blend
        out[k] = box
        prev = box
    return out


def last_seen(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(F, n, 2)`` with every robot that left (NaN after it was seen) held where it
    was last seen, and the mask ``(F, n)`` of those held robots.

    Examples
    --------
    >>> q = np.array([[[0.0, 0]], [[1.0, 1]], [[np.nan, np.nan]]])
    >>> held, gone = last_seen(q)
    >>> held[2].tolist(), gone[:, 0].tolist()
    ([[1.0, 1.0]], [False, False, True])
    """
    q = np.array(positions, dtype=float)
    absent = np.isnan(q).any(axis=-1)
    gone = np.zeros_like(absent)
    for k in range(1, q.shape[0]):
        fill = absent[k] & ~np.isnan(q[k - 1]).any(axis=-1)
        q[k, fill] = q[k - 1, fill]
        gone[k] = fill
    return q, gone


def result_name(result) -> str:
    """The scenario's name of a run or a mission (``"scenario"`` when it has none).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> result_name(SimpleNamespace(name="hexagon-120")), result_name(SimpleNamespace())
    ('hexagon-120', 'scenario')
    """
    return str(getattr(getattr(result, "scenario", None), "name", None)
               or getattr(result, "name", None) or "scenario")


def _frame(result, k: int, held=None):
    """Frame ``k`` of a run or of a mission (run 0): positions in ring order, which of them
    are vertex robots, the anchor's place among them, the target polygon, and where the
    robots that left the ring were last seen (``held``: ``last_seen`` of the mission)."""
    if hasattr(result, "frame_ring"):
        ring = result.frame_ring(k)
        order = ring["order"]
        q = result.positions[k, 0][order]
        vmask = np.isin(order, ring["vertices"])
        q_held, gone = held
        return (q, vmask, order.index(ring["vertices"][0]), result.frame_target(k),
                q_held[k][gone[k]])
    ring = result.ring
    return result.positions[k], ring.is_vertex, ring.anchor, result.target(), np.zeros((0, 2))


def _padded_frames(frames):
    """The frames' points padded with NaN to one length (the ring may change size)."""
    size = max(len(f[0]) + len(f[3]) + len(f[4]) for f in frames)
    for q, vmask, a, goal, gone in frames:
        pad = size - len(q) - len(goal) - len(gone)
        yield (np.vstack([q, gone, np.full((pad, 2), np.nan)]), vmask, a, goal)


def render_frames(result, count: int, size_px: int = 520):
    """Yield ``count`` RGB frames (``uint8`` arrays ``(H, W, 3)``) of the run.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> frames = list(render_frames(run_scenario("triangle-7"), 2, size_px=200))
    >>> frames[0].shape, frames[0].dtype.name
    ((200, 200, 3), 'uint8')
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times, phases = result.time, result.phase
    idx = frame_indices(times, count)
    held = last_seen(result.positions[:, 0]) if hasattr(result, "frame_ring") else None
    frames = [_frame(result, k, held) for k in idx]
    target = frames[-1][3]
    boxes = view_boxes(np.stack([np.vstack([f[0], f[3]]) for f in _padded_frames(frames)]),
                       target)
    dpi = 100
    fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    ax = fig.add_axes([0.11, 0.08, 0.85, 0.83])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7, length=2, pad=1)
    ax.set_xlabel("x [m]", fontsize=8, labelpad=1)
    ax.set_ylabel("y [m]", fontsize=8, labelpad=1)
    (ghost,) = ax.plot([], [], "--", color="tab:green", lw=1.2, alpha=0.7)
    (edges,) = ax.plot([], [], "-", color="0.6", lw=0.8)
    dots = ax.scatter([], [], s=9, color="tab:blue")
    verts = ax.scatter([], [], s=36, color="tab:red", zorder=3)
    anchor = ax.scatter([], [], s=90, marker="*", color="black", zorder=4)
    left = ax.scatter([], [], s=40, marker="x", color="0.5", zorder=3, linewidths=1.5)
    title = fig.text(0.5, 0.955, "", ha="center", va="center",
                     fontsize=max(7.0, min(11.0, 11.0 * size_px / 520)))
    name = result_name(result)
    try:
        for j, k in enumerate(idx):
            q, vmask, anchor_at, goal, gone = frames[j]
            left.set_offsets(gone)
            closed = np.vstack([q, q[:1]])
            edges.set_data(closed[:, 0], closed[:, 1])
            tclosed = np.vstack([goal, goal[:1]])
            ghost.set_data(tclosed[:, 0], tclosed[:, 1])
            dots.set_offsets(q[~vmask])
            verts.set_offsets(q[vmask])
            anchor.set_offsets(q[[anchor_at]])
            cx, cy, h = boxes[j]
            ax.set_xlim(cx - h, cx + h)
            ax.set_ylim(cy - h, cy + h)
            title.set_text(f"{name}   t = {times[k]:.1f} s   {phases[k]} phase")
            fig.canvas.draw()
            buf = np.asarray(fig.canvas.buffer_rgba())
            yield buf[..., :3].copy()
    finally:
        plt.close(fig)


def _counted(items, progress):
    for it in items:
        yield it
        progress(1)


_SWATCH = ["#1f77b4", "#d62728", "#2ca02c", "#000000", "#999999", "#ffffff", "#9ecae1",
           "#f4a6a6", "#a8d8a8"]


def _palette(rgb: np.ndarray):
    """The first frame plus blocks of every drawing colour, so the shared GIF palette holds
    them all (the vertex robots may be off the first frame's colours)."""
    from PIL import Image

    h, w, _ = rgb.shape
    strip = np.zeros((h // 4, w, 3), dtype=np.uint8)
    blocks = np.array_split(np.arange(w), len(_SWATCH))
    for cols, hexcol in zip(blocks, _SWATCH):
        strip[:, cols] = [int(hexcol[i:i + 2], 16) for i in (1, 3, 5)]
    return Image.fromarray(np.vstack([rgb, strip, strip]))


def write_animation(result, path, fps: int = 15, duration: float = 10.0,
                    size_px: int = 520, progress=None) -> Path:
    """Write a GIF or MP4 (by the file's suffix) of ``duration`` seconds at ``fps``
    (``progress(1)`` after each frame rendered).

    Examples
    --------
    >>> import tempfile, os
    >>> from polyformation.sim.simulation import run_scenario
    >>> p = write_animation(run_scenario("triangle-7"), os.path.join(tempfile.mkdtemp(), "a.gif"),
    ...                     fps=5, duration=1.0, size_px=200)
    >>> p.read_bytes()[:6]
    b'GIF89a'
    """
    from ..io.files import atomic_write_bytes

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError(f"animation file must end in .gif or .mp4, got '{path.name}'")
    if not (0 < fps <= 60):
        raise InputError(f"--fps must be in 1..60, got {fps}")
    if not (0 < duration <= 600):
        raise InputError(f"--duration must be in (0, 600] seconds, got {duration}")
    count = max(2, int(round(fps * duration)))
    frames = render_frames(result, count, size_px=size_px)
    if progress is not None:
        frames = _counted(frames, progress)
    if suffix == ".gif":
        from PIL import Image

        images = []
        palette = None
        for rgb in frames:
            im = Image.fromarray(rgb)
            if palette is None:
                palette = _palette(rgb).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
            images.append(im.quantize(palette=palette, dither=Image.Dither.NONE))
        buf = io.BytesIO()
        images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(round(1000 / fps)), loop=0, optimize=True)
        return atomic_write_bytes(path, buf.getvalue())
    try:
        import imageio_ffmpeg
    except ImportError:
        raise InputError("MP4 needs imageio-ffmpeg: pip install 'polyformation[video]' "
                         "(or write a .gif)") from None
    from ..io.files import atomic_target

    with atomic_target(path) as tmp:
        writer = imageio_ffmpeg.write_frames(str(tmp), (size_px, size_px), fps=fps, quality=7,
                                             macro_block_size=8)
        writer.send(None)
        for rgb in frames:
            writer.send(np.ascontiguousarray(rgb))
        writer.close()
    return path
