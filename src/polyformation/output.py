"""Writing results to disk: ``summary.json``, trajectories, figures. Every file is written to a
temporary name and renamed into place, so an interrupted write never leaves half a file.

Examples
--------
>>> import tempfile
>>> from polyformation.simulation import run_scenario
>>> d = tempfile.mkdtemp()
>>> sorted(p.name for p in write_run(run_scenario("triangle-7"), d, figures=False))
['result.npz', 'run.json', 'summary.json', 'trajectories.csv', 'trajectories.npz']
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_target", "atomic_write_bytes", "write_run", "write_mission", "load_run",
           "load_mission", "FIGURES"]

#: Figure files written by ``write_run`` and the plotting function behind each.
FIGURES = {
    "snapshots.png": "plot_snapshots",
    "formation.png": "plot_formation",
    "vertex_errors.png": "plot_vertex_errors",
    "vertex_speeds.png": "plot_vertex_speeds",
    "estimates.png": "plot_estimates",
}


@contextlib.contextmanager
def atomic_target(path):
    """Yield a temporary path beside ``path``; on success it is renamed to ``path`` (mode as
    for a new file), on failure removed. Readers see the old file or the new one, never half.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "x.txt"
    >>> with atomic_target(p) as tmp:
    ...     _ = tmp.write_text("done")
    >>> p.read_text()
    'done'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = atomic_write_bytes(pathlib.Path(tempfile.mkdtemp()) / "a.txt", b"hello")
    >>> p.read_bytes()
    b'hello'
    """
    with atomic_target(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def figure_png(fig, dpi: int = 110) -> bytes:
    """A figure as PNG bytes (the figure is closed)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def write_run(result, out_dir, figures: bool = True) -> list[Path]:
    """Write a run's ``summary.json``, ``trajectories.npz`` / ``.csv`` and PNG figures.

    ``trajectories.npz`` holds ``time`` (T,), ``phase`` (T,), ``positions`` and ``velocities``
    (T, n, 2), ``vertices`` (m,), ``r_star`` (m, 2), ``vertex_errors`` (formation steps + 1, m)
    and, when estimated, ``estimates`` (estimation steps + 1, m).
    ``trajectories.csv`` has one row per recorded frame and robot:
    ``time,phase,robot,x,y,vx,vy``.
    ``result.npz`` and ``run.json`` hold everything else, so that ``load_run`` gives back an
    identical result object.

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
    written.extend(_write_state(result, out))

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
            written.append(atomic_write_bytes(out / name, figure_png(fig)))
    return written


def write_mission(result, out_dir, figures: bool = True) -> list[Path]:
    """Write a mission's ``summary.json`` (events, every estimate, recovery times),
    ``mission.npz`` (``time`` (T,), ``positions`` (T, B, ids, 2) with NaN for robots not in the
    ring, ``max_error`` (steps + 1, B), final ``q`` and ``v``, ``order``, ``vertices``,
    ``r_star``) and ``mission.png``; each file atomically.

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.simulation import run_scenario
    >>> res = run_scenario("triangle-7", perturbations={"delay": 2})
    >>> sorted(f.name for f in write_mission(res, tempfile.mkdtemp()))
    ['mission.npz', 'mission.png', 'summary.json']
    """
    out = Path(out_dir)
    written = [atomic_write_bytes(out / "summary.json",
                                  (json.dumps(result.summary(), indent=2) + "\n").encode())]
    buf = io.BytesIO()
    np.savez_compressed(buf, time=result.record_steps * result.dt, steps=result.record_steps,
                        positions=result.positions, max_error=result.max_error, q=result.q,
                        v=result.v, order=np.asarray(result.order),
                        vertices=np.asarray(result.vertices), r_star=result.r_star,
                        converged=result.converged, frame_topology=result.frame_topology,
                        frame_counting=result.frame_counting,
                        topologies=np.asarray(json.dumps(result.topologies)),
                        initial_order=np.asarray(result.initial_order))
    written.append(atomic_write_bytes(out / "mission.npz", buf.getvalue()))
    if figures:
        written.append(atomic_write_bytes(out / "mission.png", figure_png(result.plot())))
    return written


def _phase_arrays(prefix: str, phase) -> dict:
    out = {}
    for f in dataclasses.fields(phase):
        value = getattr(phase, f.name)
        if value is None:
            continue
        out[f"{prefix}.{f.name}"] = np.asarray(value)
    return out


def _write_state(result, out: Path) -> list[Path]:
    from . import __version__

    sc = result.scenario
    data = sc.model_dump(mode="json", exclude={"base_dir"})
    for key in ("polygon", "shape", "radius", "polygon_file"):
        data[key] = None
    data["r_star"] = result.r_star.tolist()  # the resolved polygon, exactly
    data["vertices"] = list(result.ring.vertices)
    if sc.initial.positions is not None and sc.base_dir is not None:
        data["initial"]["positions"] = str(Path(sc.base_dir) / sc.initial.positions)
    meta = {"format": 1, "version": __version__, "scenario": data,
            "checks": [dataclasses.asdict(c) for c in result.checks]}
    arrays = _phase_arrays("form", result.formation)
    if result.estimation is not None:
        arrays.update(_phase_arrays("est", result.estimation))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return [atomic_write_bytes(out / "result.npz", buf.getvalue()),
            atomic_write_bytes(out / "run.json", (json.dumps(meta, indent=2) + "\n").encode())]


def _phase_from(cls, prefix: str, z) -> object:
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}"
        if key not in z:
            continue
        value = z[key]
        scalar = str(f.type) in ("int", "float", "str", "bool")
        kwargs[f.name] = value.item() if scalar else value
    return cls(**kwargs)


def load_mission(directory):
    """Read a mission written by ``write_mission`` back (``load_run`` calls this for a mission
    folder).

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.simulation import run_scenario
    >>> res = run_scenario("triangle-7", perturbations={"noise_velocity": 1e-4})
    >>> d = tempfile.mkdtemp()
    >>> _ = write_mission(res, d, figures=False)
    >>> again = load_mission(d)
    >>> bool((again.q == res.q).all()), again.summary() == res.summary()
    (True, True)
    """
    from .errors import InputError
    from .mission import MissionResult
    from .perturb import Perturbations

    d = Path(directory)
    try:
        meta = json.loads((d / "summary.json").read_text())
        z = np.load(d / "mission.npz", allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{d} is not a mission folder (no summary.json / mission.npz)") from None
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read the mission in {d}: {e}") from None
    try:
        with z:
            p = dict(meta["perturbations"])
            p["crashes"] = tuple(p.get("crashes", ()))
            res = MissionResult(
                dt=meta["dt"], steps=meta["steps"], formation_start=meta["formation_start"],
                tolerance=meta["tolerance"], perturbations=Perturbations(**p),
                events=meta["events"], estimates=meta["estimates"], max_error=z["max_error"],
                converged=z["converged"], q=z["q"], v=z["v"], record_steps=z["steps"],
                positions=z["positions"], order=z["order"].tolist(),
                vertices=z["vertices"].tolist(), r_star=z["r_star"],
                initial_order=z["initial_order"].tolist(),
                initial_vertices=meta["initial_vertices"], name=meta["scenario"],
                stable=meta["stable"], topologies=json.loads(str(z["topologies"])),
                frame_topology=z["frame_topology"], frame_counting=z["frame_counting"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"cannot read the mission in {d}: {e}") from None
    return res


def load_run(directory):
    """Read a run written by ``write_run`` / ``RunResult.save`` back into a ``RunResult``.

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.simulation import run_scenario
    >>> res = run_scenario("triangle-7")
    >>> d = tempfile.mkdtemp()
    >>> _ = write_run(res, d, figures=False)
    >>> again = load_run(d)
    >>> bool((again.positions == res.positions).all()), again.summary() == res.summary()
    (True, True)
    """
    from .analysis import ChainCheck
    from .engine import EstimationPhase, FormationPhase
    from .errors import InputError
    from .scenario import scenario_from_dict
    from .simulation import RunResult

    d = Path(directory)
    if (d / "mission.npz").exists() and not (d / "run.json").exists():
        return load_mission(d)
    try:
        meta = json.loads((d / "run.json").read_text())
        z = np.load(d / "result.npz", allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{d} is not a run folder (no run.json / result.npz; write one with "
                         "`polyform run SCENARIO --out DIR`)") from None
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read the run in {d}: {e}") from None
    sc = scenario_from_dict(meta["scenario"], source=str(d / "run.json"))
    with z:
        form = _phase_from(FormationPhase, "form", z)
        est = _phase_from(EstimationPhase, "est", z) if "est.strategy" in z else None
    checks = [ChainCheck(**c) for c in meta.get("checks", [])]
    return RunResult(scenario=sc, ring=sc.ring(), r_star=sc.desired_r_star(), estimation=est,
                     formation=form, checks=checks)
