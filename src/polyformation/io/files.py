"""Result folders on disk: ``summary.json``, trajectories, the exact state, and any figures
handed in as PNG bytes. Every file is written to a temporary name and renamed into place, so an
interrupted write never leaves half a file. Reading gives back the raw metadata and arrays; the
result classes (``sim``) rebuild themselves from them, so nothing here imports an engine or a
plotting library.

Examples
--------
>>> import tempfile
>>> from polyformation.sim.simulation import run_scenario
>>> d = tempfile.mkdtemp()
>>> sorted(p.name for p in write_run(run_scenario("triangle-7"), d))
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

from ..errors import InputError

__all__ = ["atomic_target", "atomic_write_bytes", "check_writable", "check_writable_file",
           "write_run",
           "write_mission", "read_run_folder", "read_mission_folder", "phase_arrays",
           "phase_kwargs", "pack_topologies", "unpack_topologies"]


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


def write_run(result, out_dir, figures: dict | None = None) -> list[Path]:
    """Write a run's ``summary.json``, ``trajectories.npz`` / ``.csv`` and PNG figures.

    ``trajectories.npz`` holds ``time`` (T,), ``phase`` (T,), ``positions`` and ``velocities``
    (T, n, 2), ``vertices`` (m,), ``r_star`` (m, 2), ``vertex_errors`` (formation steps + 1, m)
    and, when estimated, ``estimates`` (estimation steps + 1, m).
    ``trajectories.csv`` has one row per recorded frame and robot:
    ``time,phase,robot,x,y,vx,vy``.
    ``result.npz`` and ``run.json`` hold everything else, so that ``load_run`` gives back an
    identical result object. ``figures`` maps file names to PNG bytes (``viz.plotting.
    run_figures``), written beside the data.

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.sim.simulation import run_scenario
    >>> files = write_run(run_scenario("triangle-7"), tempfile.mkdtemp(), {"a.png": b"x"})
    >>> "a.png" in [f.name for f in files]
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

    written.extend(_write_figures(out, figures))
    return written


def write_flight(result, out_dir, figures: dict | None = None) -> list[Path]:
    """Beside a flight's run folder: ``flight.json`` (the ``polyform fly`` summary),
    ``flight.npz`` (every setpoint: ``t`` (T,), ``phase`` (T,, index into ``body.PHASES``),
    ``ref``, ``vel`` and ``flown`` (T, n, 3); ``pred_*`` the same for the kinematic
    prediction), ``setpoints.csv`` (one row per setpoint and drone: ``t,phase,drone,x,y,z,vx,
    vy,vz,flown_x,flown_y,flown_z``), for cflib ``packets.csv`` (every packet cflib was handed:
    ``t,drone,uri,port,channel,kind,data``), and the figures given as PNG bytes."""
    out = Path(out_dir)
    written = [atomic_write_bytes(out / "flight.json",
                                  (json.dumps(result.summary(), indent=2) + "\n").encode())]
    log = result.log
    arrays = dict(log)
    for k, v in (result.predicted or {}).items():
        arrays[f"pred_{k}"] = v
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    written.append(atomic_write_bytes(out / "flight.npz", buf.getvalue()))
    lines = ["t,phase,drone,x,y,z,vx,vy,vz,flown_x,flown_y,flown_z"]
    n = log["ref"].shape[1]
    for j in range(log["t"].size):
        r, v, f = log["ref"][j], log["vel"][j], log["flown"][j]
        lines.extend(f"{log['t'][j]:.4f},{int(log['phase'][j])},{i},{r[i, 0]:.6f},"
                     f"{r[i, 1]:.6f},{r[i, 2]:.6f},{v[i, 0]:.6f},{v[i, 1]:.6f},{v[i, 2]:.6f},"
                     f"{f[i, 0]:.6f},{f[i, 1]:.6f},{f[i, 2]:.6f}" for i in range(n))
    written.append(atomic_write_bytes(out / "setpoints.csv", ("\n".join(lines) + "\n").encode()))
    stream = getattr(getattr(result, "body", None), "stream", None)
    if stream is not None:
        rows = ["t,drone,uri,port,channel,kind,data"]
        rows.extend(f"{r['t']:.4f},{r['drone']},{r['uri']},{r['port']},{r['channel']},"
                    f"{r['kind']},{r['data']}" for r in stream())
        written.append(atomic_write_bytes(out / "packets.csv", ("\n".join(rows) + "\n").encode()))
    written.extend(_write_figures(out, figures))
    return written


def _write_figures(out: Path, figures: dict | None) -> list[Path]:
    return [atomic_write_bytes(out / name, data) for name, data in (figures or {}).items()]


def write_mission(result, out_dir, figures: dict | None = None) -> list[Path]:
    """Write a mission's ``summary.json`` (events, every estimate, recovery times),
    ``mission.npz`` (``time`` (T,), ``positions`` (T, B, ids, 2) with NaN for robots not in the
    ring, ``max_error`` (steps + 1, B), final ``q`` and ``v``, ``order``, ``vertices``,
    ``r_star``) and the figures given as PNG bytes; each file atomically.

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.sim.simulation import run_scenario
    >>> res = run_scenario("triangle-7", perturbations={"delay": 2})
    >>> sorted(f.name for f in write_mission(res, tempfile.mkdtemp()))
    ['mission.npz', 'summary.json']
    """
    out = Path(out_dir)
    written = [atomic_write_bytes(out / "summary.json",
                                  (json.dumps(result.summary(), indent=2) + "\n").encode())]
    buf = io.BytesIO()
    np.savez_compressed(buf, time=result.record_steps * result.dt, steps=result.record_steps,
                        positions=result.positions, max_error=result.max_error, q=result.q,
                        v=result.v, order=np.asarray(result.order),
                        vertices=np.asarray(result.vertices), r_star=result.r_star,
                        converged=result.converged,
                        frame_topology=np.asarray(result.frame_topology, dtype=np.int64),
                        frame_counting=np.asarray(result.frame_counting, dtype=bool),
                        initial_order=np.asarray(result.initial_order, dtype=np.int64),
                        **pack_topologies(result.topologies))
    written.append(atomic_write_bytes(out / "mission.npz", buf.getvalue()))
    written.extend(_write_figures(out, figures))
    return written


def pack_topologies(topologies: list) -> dict:
    """The rings a mission went through (dicts of ``order``, ``vertices``, ``r_star``) as plain
    arrays, flat values plus offsets, so that ``numpy.load`` reads them without pickle:
    ``topology_order`` and ``topology_order_at`` (ring ``j``'s order is
    ``topology_order[at[j]:at[j + 1]]``), ``topology_vertices``, ``topology_r_star`` (one row
    per vertex robot) and ``topology_vertices_at``.

    Examples
    --------
    >>> rings = [{"order": [0, 1, 2], "vertices": [0, 2], "r_star": [[1, 0], [-1, 0]]},
    ...          {"order": [0, 2], "vertices": [0], "r_star": [[0, 0]]}]
    >>> z = pack_topologies(rings)
    >>> z["topology_order"].tolist(), z["topology_order_at"].tolist()
    ([0, 1, 2, 0, 2], [0, 3, 5])
    >>> unpack_topologies(z) == rings
    True
    """
    def flat(key, shape):
        parts = [np.asarray(t[key], dtype=float if key == "r_star" else np.int64).reshape(shape)
                 for t in topologies]
        empty = np.zeros((0,) + shape[1:], dtype=float if key == "r_star" else np.int64)
        return np.concatenate(parts) if parts else empty

    def offsets(key):
        return np.concatenate([[0], np.cumsum([len(t[key]) for t in topologies])]).astype(
            np.int64)

    return {"topology_order": flat("order", (-1,)), "topology_order_at": offsets("order"),
            "topology_vertices": flat("vertices", (-1,)),
            "topology_r_star": flat("r_star", (-1, 2)),
            "topology_vertices_at": offsets("vertices")}


def unpack_topologies(z) -> list:
    """The list of rings stored by ``pack_topologies`` (older files: a JSON string under
    ``topologies``).

    Examples
    --------
    >>> ring = {"order": [0, 1], "vertices": [0], "r_star": [[0.0, 0.0]]}
    >>> unpack_topologies(pack_topologies([ring])) == [ring]
    True
    """
    if "topology_order" not in z:
        return json.loads(str(z["topologies"]))
    oa, va = z["topology_order_at"], z["topology_vertices_at"]
    order, verts, r_star = z["topology_order"], z["topology_vertices"], z["topology_r_star"]
    return [{"order": order[oa[j]:oa[j + 1]].tolist(),
             "vertices": verts[va[j]:va[j + 1]].tolist(),
             "r_star": r_star[va[j]:va[j + 1]].tolist()} for j in range(len(oa) - 1)]


def phase_arrays(prefix: str, phase) -> dict:
    """The fields of dataclass ``phase`` as arrays named ``prefix.field`` (``None`` left out).

    Examples
    --------
    >>> import dataclasses
    >>> P = dataclasses.make_dataclass("P", [("a", int), ("b", object)])
    >>> phase_arrays("x", P(3, None))
    {'x.a': array(3)}
    """
    out = {}
    for f in dataclasses.fields(phase):
        value = getattr(phase, f.name)
        if value is None:
            continue
        out[f"{prefix}.{f.name}"] = np.asarray(value)
    return out


def check_writable_file(path) -> Path:
    """Refuse, before any work, an output file whose folder cannot be written or that names a
    folder: one line (``InputError``). Creates the parent folder.

    Examples
    --------
    >>> check_writable_file("/proc/x/movie.gif")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: cannot make the folder /proc/x: No such file or directory
    """
    path = Path(path)
    if str(path) == "" or path.is_dir():
        raise InputError(f"cannot write to {path}: it is a folder, not a file")
    check_writable(path.parent if str(path.parent) else ".")
    return path


def _write_state(result, out: Path) -> list[Path]:
    from .._version import __version__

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
    arrays = phase_arrays("form", result.formation)
    if result.estimation is not None:
        arrays.update(phase_arrays("est", result.estimation))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return [atomic_write_bytes(out / "result.npz", buf.getvalue()),
            atomic_write_bytes(out / "run.json", (json.dumps(meta, indent=2) + "\n").encode())]


def phase_kwargs(cls, prefix: str, z) -> dict:
    """The keyword arguments of dataclass ``cls`` stored under ``prefix.`` in ``z``.

    Examples
    --------
    >>> import dataclasses
    >>> P = dataclasses.make_dataclass("P", [("a", "int"), ("b", "object")])
    >>> phase_kwargs(P, "x", {"x.a": np.array(3), "x.b": np.arange(2)})
    {'a': 3, 'b': array([0, 1])}
    """
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}"
        if key not in z:
            continue
        value = z[key]
        scalar = str(f.type) in ("int", "float", "str", "bool")
        kwargs[f.name] = value.item() if scalar else value
    return kwargs


def _read(d: Path, json_name: str, npz_name: str, what: str, hint: str = "") -> tuple[dict, dict]:
    try:
        meta = json.loads((d / json_name).read_text())
        with np.load(d / npz_name, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(f"{d} is not a {what} folder (no {json_name} / {npz_name}{hint})") \
            from None
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read the {what} in {d}: {e}") from None
    if not isinstance(meta, dict):
        raise InputError(f"cannot read the {what} in {d}: {json_name} is not an object")
    return meta, arrays


def is_mission_folder(directory) -> bool:
    """Whether ``directory`` holds a mission (``mission.npz``) rather than a run."""
    d = Path(directory)
    return (d / "mission.npz").exists() and not (d / "run.json").exists()


def read_run_folder(directory) -> tuple[dict, dict]:
    """``run.json`` and the arrays of ``result.npz`` of a folder written by ``write_run``.

    Examples
    --------
    >>> read_run_folder("no-such-folder")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: no-such-folder is not a run folder (no run.json / result.npz; write one with `polyform run SCENARIO --out DIR`)
    """
    return _read(Path(directory), "run.json", "result.npz", "run",
                 "; write one with `polyform run SCENARIO --out DIR`")


def read_mission_folder(directory) -> tuple[dict, dict]:
    """``summary.json`` and the arrays of ``mission.npz`` of a folder written by
    ``write_mission``.

    Examples
    --------
    >>> import tempfile
    >>> from polyformation.sim.simulation import run_scenario
    >>> d = tempfile.mkdtemp()
    >>> _ = write_mission(run_scenario("triangle-7", perturbations={"delay": 2}), d)
    >>> meta, arrays = read_mission_folder(d)
    >>> meta["mission"], arrays["q"].shape
    (True, (1, 7, 2))
    """
    return _read(Path(directory), "summary.json", "mission.npz", "mission")


#: Folders that ``check_writable`` made in this process, outermost first in each path: a command
#: that fails or is interrupted removes those it left empty (``remove_empty_made``).
MADE_FOLDERS: list[Path] = []


def remove_empty_made() -> None:
    """Remove the folders ``check_writable`` made that are still empty (nested empty folders
    too), as a command that failed or was interrupted leaves them.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()) / "a" / "b"
    >>> _ = check_writable(d)
    >>> remove_empty_made()
    >>> d.parent.exists()
    False
    """
    while MADE_FOLDERS:
        top = MADE_FOLDERS.pop()
        for d in sorted((p for p in top.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
            with contextlib.suppress(OSError):
                d.rmdir()
        with contextlib.suppress(OSError):
            top.rmdir()


def check_writable(out_dir) -> Path:
    """Refuse, before any work, an output folder that cannot be made or written: one line
    naming it (``InputError``). Creates the folder.

    Examples
    --------
    >>> check_writable("/proc/x")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: cannot make the folder /proc/x: No such file or directory
    >>> check_writable("/proc")
    Traceback (most recent call last):
    ...
    polyformation.errors.InputError: cannot write to /proc: the folder exists but takes no new files (No such file or directory)
    """
    out = Path(out_dir)
    if str(out_dir) == "":
        raise InputError("the output folder is empty")
    if out.exists() and not out.is_dir():
        raise InputError(f"cannot write to {out}: it is a file, not a folder")
    top = out
    while not top.parent.exists() and top.parent != top:
        top = top.parent
    try:
        if not out.exists():
            out.mkdir(parents=True, exist_ok=True)
            MADE_FOLDERS.append(top.absolute())
    except OSError as e:
        raise InputError(f"cannot make the folder {out}: {e.strerror or e}") from None
    try:
        fd, tmp = tempfile.mkstemp(dir=out, prefix=".polyform-probe.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise InputError(f"cannot write to {out}: the folder exists but takes no new files "
                         f"({e.strerror or e})") from None
    return out
