"""Formation laws side by side on one scenario: the paper's law (22), the ``fast`` law and the
textbook baseline, displacement-based consensus, under the same speed limit.

Each row says how many formation steps the law needs until every vertex pair stays within the
scenario's tolerance, how far any robot goes from the start's centroid, the final vertex error,
the top speed, and whether the law is *local*: whether it uses only the paper's information
(each robot: its neighbours' relative positions and reported velocities; vertex robots: ``r*``
and their chain's count). Consensus is not local: every robot must know its own place in the
polygon. ``bound_time_s`` is the travel-time bound no law can beat: the largest distance between
a robot's start and its place in the final polygon (the anchor where it starts, the robots
evenly spaced along each edge), divided by the speed limit.

Examples
--------
>>> out = compare("triangle-7", max_speed=1.0)
>>> [r["law"] for r in out["rows"]]
['consensus', 'paper', 'fast', 'cascade']
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import atomic_write_bytes
from ..io.scenario import Scenario, load_scenario
from ..model import laws
from ..model.formation_laws import FORMATION_LAWS
from ..model.ring import vertex_errors
from ..sim.engine import first_ok_for_good
from ..sim.sensing import nearby
from ..sim.simulation import run_scenario, target_polygon

__all__ = ["compare", "final_places", "write_compare", "plot_compare", "public", "LAWS",
           "laws_compared"]

#: The baseline's row: what each robot must know and send under it (for the report).
CONSENSUS_KNOWS = ("its own place in the polygon and its neighbours' (a global frame)",
                   "nothing (it senses positions)")


def laws_compared() -> tuple[str, ...]:
    """The rows, in order: the baseline, then every registered formation law
    (``model.formation_laws``; the paper's first).

    Examples
    --------
    >>> laws_compared()[:3]
    ('consensus', 'paper', 'fast')
    """
    return ("consensus",) + FORMATION_LAWS.names()


#: The rows of the laws the package has (``laws_compared()`` adds any a plugin registers).
LAWS = laws_compared()

#: The consensus baseline's gain in steps: the lagged first-order loop is stable for
#: ``delta * lambda_max < 1`` with ``lambda_max <= 4`` on a ring; this keeps a margin.
CONSENSUS_DELTA = 0.2


def final_places(sc: Scenario) -> np.ndarray:
    """Where every robot ends ``(n, 2)``: the anchor where it starts, the robots evenly spaced
    along each edge.

    Examples
    --------
    >>> final_places(load_scenario("triangle-7")).shape
    (7, 2)
    """
    ring, r = sc.ring(), sc.desired_r_star()
    q0 = sc.initial_positions()
    corners = target_polygon(ring, r, q0[ring.anchor])
    out = np.zeros_like(q0)
    counts = ring.chain_sizes
    for j in range(ring.m):
        for k, robot in enumerate(ring.chain_robots(j)):
            out[robot] = corners[j] - k * r[j] / counts[j]
    return out


def _consensus(sc: Scenario, vmax: float | None, closest: bool = False) -> dict:
    """The baseline on the paper's discrete model (a command decided at ``k`` is flown from
    ``k + 1``), every step (with ``closest``: the closest pair over every step, and the row
    says it ran without the safety filter)."""
    ring, f = sc.ring(), sc.formation
    q = sc.initial_positions().copy()
    d = final_places(sc)
    prev, nxt = np.roll(np.arange(ring.n), 1), np.roll(np.arange(ring.n), -1)
    r_star = sc.desired_r_star()
    gain = CONSENSUS_DELTA / f.dt
    v = np.zeros_like(q)
    err = np.empty(f.max_steps + 1)
    c0 = q.mean(axis=0)
    peak, top = float(np.linalg.norm(q - c0, axis=1).max()), 0.0
    near = _closest_pair(q) if closest else None
    for k in range(f.max_steps + 1):
        err[k] = vertex_errors(ring, q, r_star).max()
        if k == f.max_steps:
            break
        new = laws.saturate(laws.displacement_consensus_law(q, q[prev], q[nxt], d, d[prev],
                                                            d[nxt], gain), vmax)
        q = laws.move(q, v, f.dt)
        if closest:
            near = min(near, _closest_pair(q))
        top = max(top, float(np.linalg.norm(v, axis=1).max()))
        v = new
        peak = max(peak, float(np.linalg.norm(q - c0, axis=1).max()))
    conv = int(first_ok_for_good(err < f.tolerance))
    extra = {"filtered": False, "closest_m": near} if closest else {}
    return {"converged_step": None if conv < 0 else conv, "peak_excursion_m": peak,
            "final_vertex_error": float(err[-1]), "max_speed_m_s": top,
            "estimation_steps": 0, "_error": err, **extra}


def _closest_pair(q) -> float:
    """The closest two robots at positions ``q`` ``(n, 2)`` (``sim.sensing.nearby``'s)."""
    return float(nearby(q[None], np.ones(q.shape[0], dtype=bool), 0.0)[2][0])


def _program(sc: Scenario, law: str, vmax: float | None, skip_estimation: bool) -> dict:
    """The paper's law or the fast law, through the robot program (the mission engine with
    the speed limit), every step recorded."""
    one = sc.replace(formation={"law": law}, perturbations={"max_speed": vmax})
    res = run_scenario(one, skip_estimation=skip_estimation, record_every=1)
    s = res.summary()
    pos = res.positions[:, 0]
    c0 = one.initial_positions().mean(axis=0)
    steps = np.diff(pos, axis=0) / one.formation.dt
    return {"converged_step": s["formation_converged_step"],
            "peak_excursion_m": float(np.nanmax(np.linalg.norm(pos - c0, axis=-1))),
            "final_vertex_error": float(s["final_vertex_error"]),
            "max_speed_m_s": float(np.nanmax(np.linalg.norm(steps, axis=-1))),
            "estimation_steps": int(s.get("estimation_steps") or 0),
            "gain_delta": float(one.formation.alpha * one.formation.dt),
            "beta": one.formation.beta,
            "_error": np.asarray(res.max_error)[:, 0][res.formation_start:],
            **({} if s.get("safety") is None else {
                "filtered": True, "closest_m": s["safety"]["closest"],
                "filter_acted": s["safety"]["acted"], "held_up": s["safety"]["held_up"]})}


def compare(scenario, *, max_speed: float | None = 1.0, skip_estimation: bool = True,
            progress=None, safety: dict | None = None) -> dict:
    """Every law of ``LAWS`` on ``scenario``'s formation (the counts estimated first unless
    ``skip_estimation``), under ``max_speed`` (m/s; ``None``: no limit). Returns the JSON
    object of ``polyform compare`` (with each row's error series, ``public`` drops them).

    ``safety``: ``[safety]`` keys (``radius``, ``sensing_radius``, ...) over the scenario's
    own: the laws of the robot program then run with every robot's safety filter, and each
    row says the closest pair it reached (the consensus baseline, which is not the robot
    program, runs without it: its row says ``filtered: false``).

    Examples
    --------
    >>> out = compare("triangle-7")
    >>> out["rows"][2]["law"], out["rows"][2]["converged_step"] < out["rows"][1]["converged_step"]
    ('fast', True)
    """
    sc = load_scenario(scenario)
    p = sc.perturbations.model()
    if sc.event_list() or p.noise_position or p.noise_velocity or p.delay or p.loss or p.crashes:
        raise InputError("polyform compare compares the laws on a plain scenario (a speed "
                         "limit and [safety] aside): leave out its perturbations and events")
    if max_speed is not None and not (np.isfinite(max_speed) and max_speed > 0):
        raise InputError(f"--max-speed must be a finite number > 0, got {max_speed}")
    filt = {**sc.safety.model_dump(exclude_none=True), **(safety or {})}
    if "radius" not in filt:
        filt = None
    elif max_speed is None:
        raise InputError("the safety filter needs a speed limit (--max-speed)")
    else:
        sc = sc.replace(perturbations={"max_speed": max_speed}, safety=filt)
    q0, places = sc.initial_positions(), final_places(sc)
    bound = (float(np.linalg.norm(q0 - places, axis=1).max() / max_speed)
             if max_speed is not None else None)
    rows = []
    for law in laws_compared():
        t = time.perf_counter()
        row = (_consensus(sc, max_speed, filt is not None) if law == "consensus"
               else _program(sc, law, max_speed, skip_estimation))
        conv = row["converged_step"]
        knows, sends = (CONSENSUS_KNOWS if law == "consensus" else
                        (FORMATION_LAWS.get(law).knows, FORMATION_LAWS.get(law).sends))
        rows.append({"law": law, "local": law != "consensus", **row,
                     "converged_time_s": None if conv is None else conv * sc.formation.dt,
                     "knows": knows, "sends": sends,
                     "wall_s": time.perf_counter() - t})
        if progress is not None:
            progress(1)
    return {"scenario": sc.name, "robots": sc.robots, "dt": sc.formation.dt,
            "tolerance": sc.formation.tolerance, "max_speed": max_speed,
            "bound_time_s": bound, "skip_estimation": skip_estimation, "rows": rows,
            "safety": None if filt is None else {
                "radius": sc.safety_model().radius, "sensing": sc.safety_model().sensing}}


def public(out: dict) -> dict:
    """``compare``'s object without the per-step series (the JSON of ``polyform compare``).

    Examples
    --------
    >>> "_error" in public(compare("triangle-7"))["rows"][0]
    False
    """
    return {**out, "rows": [{k: v for k, v in r.items() if not k.startswith("_")}
                            for r in out["rows"]]}


def plot_compare(out: dict):
    """The largest vertex error of each law against time (log scale), with the tolerance and
    the travel-time bound.

    Examples
    --------
    >>> len(plot_compare(compare("triangle-7")).axes)
    1
    """
    from ..viz.plotting import plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    dt = out["dt"]
    for r in out["rows"]:
        err = r["_error"]
        ax.semilogy(np.arange(err.size) * dt, np.maximum(err, 1e-16),
                    label=f"{r['law']}{'' if r['local'] else ' (not local)'}")
    ax.axhline(out["tolerance"], color="0.5", ls=":", lw=1, label="tolerance")
    if out["bound_time_s"]:
        ax.axvline(out["bound_time_s"], color="k", ls="--", lw=1, label="travel-time bound")
    done = [r["converged_time_s"] for r in out["rows"] if r["converged_time_s"] is not None]
    if done:
        ax.set_xlim(0, 1.3 * max(done + [out["bound_time_s"] or 0]))
    ax.set_xlabel("formation time [s]")
    ax.set_ylabel("largest vertex error [m]")
    ax.set_title(f"{out['scenario']}: formation laws under {out['max_speed']} m/s")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_compare(out: dict, directory) -> list[Path]:
    """``compare.json``, ``compare.md`` (a table) and ``compare.png`` in ``directory``.

    Examples
    --------
    >>> import tempfile
    >>> sorted(p.name for p in write_compare(compare("triangle-7"), tempfile.mkdtemp()))
    ['compare.json', 'compare.md', 'compare.png']
    """
    from ..viz.plotting import figure_png

    d = Path(directory)
    files = [atomic_write_bytes(d / "compare.json",
                                (json.dumps(public(out), indent=2) + "\n").encode()),
             atomic_write_bytes(d / "compare.png", figure_png(plot_compare(out)))]
    lines = [f"# Formation laws on {out['scenario']} ({out['robots']} robots)", "",
             "![largest vertex error against time](compare.png)", "",
             f"dt = {out['dt']:g} s, tolerance {out['tolerance']:g} m, speed limit "
             f"{out['max_speed']} m/s; travel-time bound "
             + (f"{out['bound_time_s']:.1f} s." if out["bound_time_s"] else "none."), "",
             "| law | local | steps to form | time [s] | over the bound | peak excursion [m] | "
             "final vertex error [m] | top speed [m/s] | each robot knows |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        t = r["converged_time_s"]
        over = (f"{t / out['bound_time_s']:.2f}" if t is not None and out["bound_time_s"]
                else "-")
        lines.append(f"| {r['law']} | {'yes' if r['local'] else 'no'} | "
                     f"{r['converged_step'] if r['converged_step'] is not None else 'not formed'}"
                     f" | {t if t is None else round(t, 1)} | {over} | "
                     f"{r['peak_excursion_m']:.2f} | {r['final_vertex_error']:.2e} | "
                     f"{r['max_speed_m_s']:.2f} | {r['knows']} |")
    files.append(atomic_write_bytes(d / "compare.md", ("\n".join(lines) + "\n").encode()))
    return files
