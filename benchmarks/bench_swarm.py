"""Robot processes over Zenoh on this machine: rounds per second, message latency, the time to
detect a kill, and the recovery against the mission engine's.

    python benchmarks/bench_swarm.py            # 7, 20 and 50 robot processes
    python benchmarks/bench_swarm.py --quick    # 7 and 20
    python benchmarks/bench_swarm.py --router   # also each size through one Zenoh router
    python benchmarks/bench_swarm.py --json     # one JSON object
    python benchmarks/bench_swarm.py --rates 50,200,500,1000   # the clock-driven table
    python benchmarks/bench_swarm.py --program  # one robot's instant, NumPy and compiled
    python benchmarks/bench_swarm.py --memory   # a robot process's memory (PSS, RSS)

For each size, in the same run and over the same Zenoh configuration (loopback peers, no
scouting, the same messages, channels and liveliness tokens):

- a bare lockstep ring: each process only forwards a number, the mean of its neighbours'
  (``polyform robot --bare``);
- the robot program: the paper's two phases on a ring of 4 equal chains, lockstep;

and the ratio of their rounds per second (median of ``--repeat`` runs each). Then a kill:
triangle-7 with robot 3 killed at instant 215 (150 after the switch), how long its neighbours took to
see its token go, and how many instants the formation took to be back within tolerance,
beside the mission engine's same leave event.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

import numpy as np

from polyformation.io.scenario import load_scenario, scenario_from_dict
from polyformation.sim.simulation import run_scenario
from polyformation.runtime.bare import run_bare_ring
from polyformation.runtime.launcher import equal_chains, parse_fault, run_swarm


def sizes_row(n: int, steps: int, repeat: int, router: str | None = None) -> dict:
    bare, robot, lat, cpu_b, cpu_r = [], [], [], [], []
    for _ in range(repeat):
        b = run_bare_ring(n, steps, router=router)
        r = run_swarm(equal_chains(n, 4, steps), timeout=900, router=router).info
        bare.append(b["rounds_per_s"])
        robot.append(r["rounds_per_s"])
        lat.append(r["latency_mean_ms"])
        cpu_b.append(b["cpu_per_instant_us"])
        cpu_r.append(r["cpu_per_instant_us"])
    med = statistics.median
    return {"processes": n, "router": router is not None, "bare_rounds_per_s": med(bare), "robot_rounds_per_s": med(robot),
            "ratio": med(robot) / med(bare), "latency_mean_ms": med(lat),
            "bare_cpu_us_per_instant": med(cpu_b), "robot_cpu_us_per_instant": med(cpu_r)}


def kill_row() -> dict:
    s = run_swarm("triangle-7", faults=[parse_fault("kill", "3@215")], timeout=900).summary()
    (ev,) = s["events"]
    data = load_scenario("triangle-7").model_dump(mode="json", exclude_none=True)
    data["events"] = [{"step": 150, "leave": 3}]
    m = run_scenario(scenario_from_dict(data, source="triangle-7 + leave")).summary()
    (rec,) = m["recovery"]
    return {"detected_by": ev["detected_by"], "detected_after_ms": ev["detected_after_ms"],
            "fault_instant": ev["fault_instant"], "detected_instants": ev["detected_instants"],
            "swarm_recovered_after_instants": ev["recovered_instant"] - ev["instant"],
            "mission_recovered_after_instants": rec["recovered_instant"] - rec["instant"]}


def rate_row(hz: float, steps: int = 300) -> dict:
    """triangle-7 on a wall clock at ``hz``: what the stale inputs do to the counts."""
    s = run_swarm("triangle-7", rate=hz, formation_steps=steps, timeout=900).summary()
    inputs = 2 * 7 * (s["estimation_steps"] + s["formation_steps"])
    return {"rate_hz": hz, "stale_fraction": s["stale_inputs"] / inputs,
            "chains": [(c["robots"], c["estimate"], c["stopped_step"]) for c in s["chains"]],
            "switch_instant": s["switch_instant"], "final_vertex_error": s["final_vertex_error"],
            "formation_converged_step": s["formation_converged_step"],
            "messages_dropped": s["messages_dropped"]}


def program_row() -> dict:
    """One robot's instant: the NumPy program against the compiled one (median of 5 runs of
    2000 instants, µs), and a robot process's start (CPU s: imports and the compiled code)."""
    import resource
    import subprocess
    import time

    from polyformation.robot.compiled import FastRobot
    from polyformation.robot.program import Inbox, Params, Robot

    p = Params.make(delta_e=0.1, dt=1.0, alpha_f=0.3)
    q, qp, qs = np.zeros(2), np.ones(2), -np.ones(2)
    out = {}
    for vertex in (False, True):
        for cls in (Robot, FastRobot):
            times = []
            for _ in range(5):
                r = cls(p, vertex=vertex, counting=True)
                box = Inbox.one((np.array([0.1, 0.2]), 1), (np.array([0.1, 0.2]), 1))
                t = time.perf_counter()
                for k in range(2000):
                    r.step(k, box, q=q, q_pred=qp, q_succ=qs)
                times.append((time.perf_counter() - t) / 2000 * 1e6)
            out[f"{cls.__name__}_{'vertex' if vertex else 'plain'}_us"] = statistics.median(times)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", "import polyformation.cli; from polyformation.robot "
                    "import node, compiled; compiled._warm()"], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    out["process_start_cpu_s"] = (after.ru_utime + after.ru_stime
                                  - before.ru_utime - before.ru_stime)
    return out


def memory_row() -> dict:
    """The memory of triangle-7's robot processes: each one's largest proportional set size
    (shared pages split among the processes that share them) and resident set size over the
    run, MB, the smallest and largest of the 7 (what ``runtime.capacity.ROBOT_PROCESS_MB`` stands
    for)."""
    import threading
    import time
    from pathlib import Path

    seen: dict = {}

    def sample(info):
        """Every half second until the processes end: each one's largest PSS and RSS."""
        alive = True
        while alive:
            time.sleep(0.5)
            alive = False
            for rid, pid in info["pids"].items():
                try:
                    text = Path(f"/proc/{pid}/smaps_rollup").read_text()
                except OSError:
                    continue
                alive = True
                vals = {ln.split(":")[0]: int(ln.split()[1]) / 1024 for ln in text.splitlines()
                        if ln.split(":")[0] in ("Rss", "Pss")}
                old = seen.get(rid, {"Rss": 0.0, "Pss": 0.0})
                seen[rid] = {k: max(old[k], vals.get(k, 0.0)) for k in old}

    threads = []

    def start(info):
        threads.append(threading.Thread(target=sample, args=(info,)))
        threads[-1].start()

    run_swarm("triangle-7", formation_steps=3000, timeout=900, on_start=start)
    for t in threads:
        t.join()
    pss = [v["Pss"] for v in seen.values()]
    rss = [v["Rss"] for v in seen.values()]
    return {"processes": len(seen), "pss_mb": [min(pss), max(pss)],
            "rss_mb": [min(rss), max(rss)]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="7 and 20 processes only")
    ap.add_argument("--repeat", type=int, default=3, help="runs per size (median)")
    ap.add_argument("--steps", type=int, default=3000, help="formation instants per run")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--rates", default="", help="also triangle-7 at these clock rates [Hz], "
                    "e.g. 50,200,500,1000")
    ap.add_argument("--program", action="store_true", help="only one robot's instant, NumPy "
                    "against compiled, and a process's start")
    ap.add_argument("--memory", action="store_true", help="only the memory of a robot "
                    "process")
    ap.add_argument("--router", action="store_true", help="also every size with the robots "
                    "clients of one Zenoh router (the bare ring too)")
    a = ap.parse_args(argv)
    if a.memory:
        print(json.dumps(memory_row()))
        return 0
    if a.program:
        print(json.dumps(program_row()))
        return 0
    if a.rates:
        for hz in a.rates.split(","):
            print(json.dumps(rate_row(float(hz))), flush=True)
        return 0
    sizes = (7, 20) if a.quick else (7, 20, 50)
    rows = [sizes_row(n, a.steps, a.repeat) for n in sizes]
    if a.router:
        rows += [sizes_row(n, a.steps, a.repeat, router="") for n in sizes]
    kill = kill_row()
    if a.json:
        print(json.dumps({"sizes": rows, "kill": kill}))
        return 0
    print(f"{'processes':>9} {'router':>6} {'bare r/s':>9} {'robot r/s':>9} {'ratio':>6} {'latency ms':>10} "
          f"{'cpu us/inst bare':>16} {'robot':>6}")
    for r in rows:
        print(f"{r['processes']:>9} {'yes' if r['router'] else 'no':>6} "
              f"{r['bare_rounds_per_s']:>9.0f} {r['robot_rounds_per_s']:>9.0f} "
              f"{r['ratio']:>6.2f} {r['latency_mean_ms']:>10.2f} "
              f"{r['bare_cpu_us_per_instant']:>16.0f} {r['robot_cpu_us_per_instant']:>6.0f}")
    print(f"kill of robot 3 (triangle-7, instant 215, 150 after the switch): detected by robots "
          f"{kill['detected_by']} after {kill['detected_after_ms']} ms; formation back within "
          f"tolerance after {kill['swarm_recovered_after_instants']} instants (mission engine: "
          f"{kill['mission_recovered_after_instants']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
