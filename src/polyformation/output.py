"""Writing results to disk: ``summary.json``, trajectories, figures. Every file is written to a
temporary name and renamed into place, so an interrupted write never leaves half a file.

Examples
--------
>>> import tempfile
>>> from polyformation.simulation import run_scenario
>>> d = tempfile.mkdtemp()
>>> sorted(p.name for p in write_run(run_scenario("triangle-7"), d, figures=False))
['summary.json', 'trajectories.csv', 'trajectories.npz']
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_write_bytes", "write_run", "FIGURES"]

#: Figure files written by ``write_run`` and the plotting function behind each.
FIGURES = {
    "snapshots.png": "plot_snapshots",
    "formation.png": "plot_formation",
    "vertex_errors.png": "plot_vertex_errors",
    "vertex_speeds.png": "plot_vertex_speeds",
    "estimates.png": "plot_estimates",
}


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = atomic_write_bytes(pathlib.Path(tempfile.mkdtemp()) / "a.txt", b"hello")
    >>> p.read_bytes()
    b'hello'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _figure_bytes(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_run(result, out_dir, figures: bool = True) -> list[Path]:
    """Write a run's ``summary.json``, ``trajectories.npz`` / ``.csv`` and PNG figures.

    ``trajectories.npz`` holds ``time`` (T,), ``phase`` (T,), ``positions`` and ``velocities``
    (T, n, 2), ``vertices`` (m,), ``r_star`` (m, 2), ``vertex_errors`` (formation steps + 1, m)
    and, when estimated, ``estimates`` (estimation steps + 1, m).
    ``trajectories.csv`` has one row per recorded frame and robot:
    ``time,phase,robot,x,y,vx,vy``.

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.simulation import run_scenario
    >>> files = write_run(run_scenario("triangle-7"), tempfile.mkdtemp())
    >>> "snapshots.png" in [f.name for f in files]
    True
    """
    out = Path(out_dir)
    written = []
    summary = json.dumps(result.summary(), indent=2) + "\n"
    written.append(atomic_write_bytes(out / "summary.json", summary.encode()))

    arrays = {
        "time": result.time,
        "phase": result.phase.astype(str),
        "positions": result.positions,
        "velocities": result.velocities,
        "vertices": np.asarray(result.ring.vertices),
        "r_star": result.r_star,
        "vertex_errors": result.formation.vertex_errors,
    }
    if result.estimation is not None:
        arrays["estimates"] = result.estimation.value
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    written.append(atomic_write_bytes(out / "trajectories.npz", buf.getvalue()))

    t, ph, pos, vel = result.time, result.phase, result.positions, result.velocities
    n = result.ring.n
    lines = ["time,phase,robot,x,y,vx,vy"]
    robots = np.arange(n)
    for k in range(t.size):
        block = np.column_stack([robots, pos[k], vel[k]])
        lines.extend(f"{t[k]:.6g},{ph[k]},{int(r)},{x:.9g},{y:.9g},{vx:.9g},{vy:.9g}"
                     for r, x, y, vx, vy in block)
    written.append(atomic_write_bytes(out / "trajectories.csv", ("\n".join(lines) + "\n").encode()))

    if figures:
        from . import plotting

        for name, func in FIGURES.items():
            if name == "estimates.png" and result.estimation is None:
                continue
            fig = getattr(plotting, func)(result)
            written.append(atomic_write_bytes(out / name, _figure_bytes(fig)))
    return written
