"""The cascade law against the fast law and the travel-time bound, from random starts, with
every robot's safety filter on.

    python benchmarks/bench_cascade.py                  # rings of 60 to 500 robots
    python benchmarks/bench_cascade.py --quick          # 60 and 120 robots only
    python benchmarks/bench_cascade.py --no-filter --json
    python benchmarks/bench_cascade.py --quick --spacing 0.45   # placed robots a fence

Each case's polygon is a regular one, a star or a random convex polygon (its chains in
proportion to its edges, so unequal), sized so that no two of its robots end closer than
0.75 m (``--spacing``; three safety radii: a robot can pass between any two placed ones). The
robots start uniformly at random in the square that holds the polygon, at least 0.3 m apart
(so the safety radius, 0.25 m, holds at the start), with the anchor where the polygon then
lies centred on the square. The formation runs from the true counts on the kinematic
integrator (dt = 0.05 s, speed limit 1 m/s), for three travel bounds. For each run: the
steps until every vertex pair stays within 1e-3 m, over the travel-time bound (the largest
distance between a robot's start and its place in the final polygon, over the speed limit:
no law can finish sooner; both laws end on the same polygon), the steps until every robot is
within 1e-3 m of its place over the same bound, the closest pair over every instant (the
filter's record) and the excursion (the largest distance of a robot from the start's
centroid, over the start's and the target's larger radius).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from polyformation.io.scenario import load_scenario
from polyformation.model.shapes import auto_vertices, shape_polygon
from polyformation.sim.simulation import run_scenario
from polyformation.studies.compare import final_places

RADIUS, VMAX, DT, GAP = 0.25, 1.0, 0.05, 0.3
#: The closest two robots end: three safety radii, so that a robot can pass between any two
#: that have reached their places (under ``2 RADIUS`` the placed robots are a fence no robot
#: passes, and under ``RADIUS`` the polygon cannot be formed at all).
SPACING = 3 * RADIUS


def start(rng, n: int, half: float, fixed=None) -> np.ndarray:
    """``n`` points uniform in ``[-half, half]^2``, each at least ``GAP`` from the others
    (``fixed``: ``(robot, point)``, one robot's start given)."""
    q = np.empty((0, 2)) if fixed is None else np.asarray(fixed[1], dtype=float)[None]
    while len(q) < n:
        p = rng.uniform(-half, half, 2)
        if not len(q) or np.hypot(*(q - p).T).min() >= GAP:
            q = np.vstack([q, p])
    if fixed is not None:  # the given robot's start in its place in the ring
        q = np.insert(q[1:], fixed[0], q[0], axis=0)
    return q


def cases(quick: bool, spacing: float = SPACING):
    for n in ((60, 120) if quick else (60, 120, 250, 500)):
        for k, shape in enumerate(("regular:6", "star:5", "random")):
            yield {"robots": n, "shape": shape, "seed": n + k, "spacing": spacing}


def polygon(rng, case: dict):
    """The case's polygon, centred on the origin and sized so that no two robots end closer
    than ``case["spacing"]`` (along an edge, or across a star's sharp tip), and its vertex
    robots (chains in proportion to the edges; ``random``: a convex polygon of 5 corners at random angles, so its chains are
    unequal)."""
    n, shape = case["robots"], case["shape"]
    if shape == "random":  # corners at least 0.5 rad apart: no edge all but empty
        ang = np.sort(rng.uniform(0, 2 * np.pi, 5))
        while np.diff(np.r_[ang, ang[0] + 2 * np.pi]).min() < 0.5:
            ang = np.sort(rng.uniform(0, 2 * np.pi, 5))
        corners = np.c_[np.cos(ang), np.sin(ang)]
    else:
        corners = shape_polygon(shape, 1.0)
    vertices = auto_vertices(n, corners)  # chains in proportion to the edges
    corners = corners - corners.mean(axis=0)
    vertices = [int(v) for v in vertices]
    unit = load_scenario({"robots": n, "polygon": corners.tolist(), "vertices": vertices,
                          "initial": {"positions": np.zeros((n, 2)).tolist()}})
    places = final_places(unit)
    d = np.linalg.norm(places[:, None] - places[None], axis=-1)
    d[np.arange(n), np.arange(n)] = np.inf
    return corners * (case.get("spacing", SPACING) / d.min()), vertices


def scenario(case: dict, law: str, safety: bool, max_steps: int) -> dict:
    """The case as a scenario: the robots start uniform in the square that holds the polygon
    (centred on it: the anchor starts where the polygon then lies around the square's centre)."""
    rng = np.random.default_rng(case["seed"])
    n = case["robots"]
    corners, vertices = polygon(rng, case)
    half = float(np.abs(corners).max())
    data = {"name": f"{case['shape']}-{n}", "robots": n, "polygon": corners.tolist(),
            "vertices": vertices,
            "formation": {"law": law, "dt": DT, "tolerance": 1e-3, "max_steps": max_steps},
            "perturbations": {"max_speed": VMAX}}
    probe = load_scenario({**data, "initial": {"positions": np.zeros((n, 2)).tolist()}})
    anchor = probe.ring().anchor  # where the polygon lies with the anchor at the origin
    data["initial"] = {"positions": start(rng, n, half, (
        anchor, -final_places(probe).mean(axis=0))).tolist()}
    if safety:
        data["safety"] = {"radius": RADIUS}
    return data


def one(case: dict, law: str, safety: bool, max_steps: int | None) -> dict:
    """One run, kept going until ``max_steps`` (default: three travel bounds) so that the
    instant every robot is at its place is measured too."""
    data = scenario(case, law, safety, max_steps or 1)
    sc = load_scenario(data)
    q0, places = sc.initial_positions(), final_places(sc)
    bound = float(np.linalg.norm(q0 - places, axis=1).max() / VMAX)
    data["formation"]["max_steps"] = max_steps or int(3 * bound / DT) + 100
    c0 = q0.mean(axis=0)
    extent = max(np.linalg.norm(q0 - c0, axis=1).max(), np.linalg.norm(places - c0, axis=1).max())
    t = time.perf_counter()
    res = run_scenario(data, skip_estimation=True, record_every=1, stop_when_formed=False)
    wall = time.perf_counter() - t
    s = res.summary()
    pos = res.positions[:, 0]
    off = np.linalg.norm(pos - places, axis=-1).max(axis=-1)
    late = np.flatnonzero(~(off < 1e-3))
    placed = int(late[-1]) + 1 if late.size else 0
    conv = s["formation_converged_step"]
    row = {"case": sc.name, "robots": sc.robots, "chains": sc.ring().chain_sizes.tolist(),
           "law": law, "filter": safety, "bound_s": round(bound, 2),
           "converged_step": conv,
           "time_over_bound": None if conv is None else round(conv * DT / bound, 3),
           "all_placed_over_bound": (round(placed * DT / bound, 3)
                                     if placed < pos.shape[0] - 1 else None),
           "excursion_over_extent": round(float(
               np.nanmax(np.linalg.norm(pos - c0, axis=-1)) / extent), 3),
           "final_vertex_error": s["final_vertex_error"], "wall_s": round(wall, 1)}
    if safety:
        row.update(closest_m=s["safety"]["closest"], acted=s["safety"]["acted"],
                   blocked=s["safety"]["blocked"], held_up=s["safety"]["held_up"])
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-filter", action="store_true")
    ap.add_argument("--law", action="append", help="cascade and/or fast (default both)")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="instants of each run (default: three travel bounds)")
    ap.add_argument("--spacing", type=float, default=SPACING,
                    help="the closest two robots end, m (default three safety radii)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for case in cases(a.quick, a.spacing):
        for law in a.law or ["cascade", "fast"]:
            row = one(case, law, not a.no_filter, a.max_steps)
            rows.append(row)
            print(json.dumps(row), flush=True)
    for law in a.law or ["cascade", "fast"]:
        x = [r["time_over_bound"] for r in rows if r["law"] == law]
        done = [v for v in x if v is not None]
        print(json.dumps({"law": law, "runs": len(x), "formed": len(done),
                          "time_over_bound_max": max(done) if done else None,
                          "time_over_bound_median": float(np.median(done)) if done else None,
                          "all_placed_over_bound_max": max(
                              (r["all_placed_over_bound"] for r in rows if r["law"] == law
                               and r["all_placed_over_bound"] is not None), default=None),
                          "closest_m": min((r.get("closest_m", np.inf) for r in rows
                                            if r["law"] == law), default=None)}), flush=True)
    if a.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
