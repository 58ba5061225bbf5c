"""A faster law (the fast law unless ``--law``) against the paper's, flown on crazyflie-7
from random starts.

    SCIPY_ARRAY_API=1 python benchmarks/bench_flight_law.py                # 20 starts, crazyflow
    SCIPY_ARRAY_API=1 python benchmarks/bench_flight_law.py --noise 0.003  # motion-capture noise
    SCIPY_ARRAY_API=1 python benchmarks/bench_flight_law.py --law cascade
    python benchmarks/bench_flight_law.py --body kinematic --starts 5 --json

Each start keeps the anchor (drone 0) where crazyflie-7 has it, so that the polygon fits in
the arena, and puts the other six drones in ring order around the arena's centre at random
angles and distances (0.8 m to the arena less 0.2 m), at least 0.6 m apart. A start the preflight refuses for either law (the estimation has no safety
filter, so its excitation can bring drones together) is reported and drawn again. The same start flies with the paper's law (the scenario's gains) and with the
fast law (``polyform fly --law fast``: its flight gains, on setpoints), each a whole flight
with the safety filter and the monitor. For each: the formation time, the travel bound that
counts the body's largest acceleration (the largest distance between a drone's place at the
formation's start and at its end, flown at the speed limit and the body's ``max_accel``), the
flown top speed, the final vertex error and the closest pair. Printed: one line per start and
how many starts meet each target (fast >= 4x faster than the paper's, within 2x the bound,
top speed under the limit, vertex error under 2 cm, separation above the radius).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys

import numpy as np

ARENA, GAP, EDGE, INNER = 2.0, 0.6, 0.2, 0.8


def random_start(seed: int, anchor) -> list:
    """Drone 0 at ``anchor``; the six others in ring order around the arena's centre, each at
    a random angle (counter-clockwise from the anchor's, in order) and a random distance from
    the centre in [``INNER``, ``ARENA - EDGE``], all at least ``GAP`` apart (redrawn until
    they are)."""
    rng = np.random.default_rng(seed)
    a0 = float(np.arctan2(anchor[1], anchor[0]))
    while True:
        ang = a0 + np.sort(rng.uniform(0.3, 2 * np.pi - 0.3, 6))
        rad = rng.uniform(INNER, ARENA - EDGE, 6)
        q = np.vstack([anchor, np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])])
        d = np.linalg.norm(q[:, None] - q[None], axis=-1) + 10 * np.eye(7)
        if d.min() >= GAP:
            return q.tolist()


def _scenario(seed: int, law: str):
    from polyformation.io.scenario import load_scenario
    from polyformation.runtime.flight import law_for_flight

    sc = load_scenario("crazyflie-7")
    sc = sc.replace(initial={"positions": random_start(seed, sc.initial_positions()[0])})
    return law_for_flight(sc, law)


def _accepted(args) -> str | None:
    """Why the preflight refuses this start on the body for either law (``None``: it flies)."""
    seed, body, law = args
    import polyformation.runtime.crazyflow_body  # noqa: F401  (crazyflow before scipy)
    from polyformation.errors import InputError
    from polyformation.runtime.flight import BODIES, _checked, _predict

    for law in ("paper", law):
        try:
            _predict(*_checked(_scenario(seed, law), False), False, BODIES.get(body))
        except InputError as e:
            return f"{law}: {e}"
    return None


def _one(args) -> dict:
    seed, law, body, noise = args
    import polyformation.runtime.crazyflow_body  # noqa: F401  (crazyflow before scipy)
    from polyformation.errors import InputError
    from polyformation.runtime.body import PHASES, BodyError
    from polyformation.runtime.flight import BODIES, fly

    sc = _scenario(seed, law)
    try:
        res = fly(sc, body, mocap_noise=noise, seed=seed)
    except (InputError, BodyError) as e:
        return {"seed": seed, "law": law, "error": str(e)}
    s = res.summary()
    log = res.log
    form = np.flatnonzero(log["phase"] == PHASES.index("formation"))
    start, end = log["flown"][form[0], :, :2], log["flown"][form[-1], :, :2]
    dist = float(np.linalg.norm(end - start, axis=-1).max())
    bound = BODIES.get(body).response.travel_bound(dist, sc.flight.max_speed)
    return {"seed": seed, "law": law, "formation_s": s["formation_time_s"], "bound_s": bound,
            "top_m_s": s["max_speed_m_s"], "vertex_error_m": s["final_vertex_error"],
            "closest_m": s["min_separation_m"], "formed": s["formation_converged_step"] is not None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--body", default="crazyflow")
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--law", default="fast", help="the law flown against the paper's")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(a.jobs) as pool:
        # starts the preflight refuses are drawn again (the estimation has no filter)
        seeds, refused, nxt = [], {}, 0
        while len(seeds) < a.starts:
            batch = list(range(nxt, nxt + a.starts - len(seeds) + 1))
            for seed, w in zip(batch, pool.map(_accepted, [(s, a.body, a.law) for s in batch])):
                if w is None:
                    seeds.append(seed)
                else:
                    refused[seed] = w
            nxt = batch[-1] + 1
        seeds = seeds[:a.starts]
        jobs = [(seed, law, a.body, a.noise) for seed in seeds for law in ("paper", a.law)]
        rows = pool.map(_one, jobs)
    by = {(r["seed"], r["law"]): r for r in rows}
    met = {"fast_4x": 0, "within_2x_bound": 0, "top_under_1": 0, "error_under_2cm": 0,
           "separation_kept": 0, "formed": 0, "flew": 0}
    lines = []
    for seed in seeds:
        p, f = by[(seed, "paper")], by[(seed, a.law)]
        if "error" in p or "error" in f:
            lines.append({"seed": seed, "paper": p.get("error"), a.law: f.get("error")})
            continue
        met["flew"] += 1
        met["formed"] += f["formed"]
        ratio = p["formation_s"] / f["formation_s"]
        met["fast_4x"] += ratio >= 4.0
        met["within_2x_bound"] += f["formation_s"] <= 2.0 * f["bound_s"]
        met["top_under_1"] += f["top_m_s"] < 1.0
        met["error_under_2cm"] += f["vertex_error_m"] < 0.02
        met["separation_kept"] += f["closest_m"] > 0.25
        lines.append({"seed": seed, "paper_s": p["formation_s"], "fast_s": f["formation_s"],
                      "speedup": round(ratio, 2), "bound_s": round(f["bound_s"], 3),
                      "over_bound": round(f["formation_s"] / f["bound_s"], 2),
                      "top_m_s": round(f["top_m_s"], 3),
                      "error_cm": round(100 * f["vertex_error_m"], 2),
                      "closest_m": round(f["closest_m"], 3)})
    out = {"body": a.body, "law": a.law, "noise_m": a.noise, "starts": a.starts, "met": met,
           "refused_before_takeoff": refused, "runs": lines}
    if a.json:
        json.dump(out, sys.stdout)
        print()
        return 0
    for row in lines:
        print(" ".join(f"{k}={v}" for k, v in row.items()))
    for seed, w in refused.items():
        print(f"seed={seed} refused by the preflight (drawn again): {w}")
    print(f"{a.law} on {a.body}, noise {a.noise:g} m, {a.starts} starts: " +
          ", ".join(f"{k} {v}/{a.starts}" for k, v in met.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
