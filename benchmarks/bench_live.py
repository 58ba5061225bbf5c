"""What the live view and the recording cost (``viz.live``, ``viz.record``), measured in
pairs: each repeat runs the thing alone and with live and record back to back (in turn first
and second), and the cost is the median over the repeats of each pair's ratio, with its
quartiles (a shared machine moves one run's CPU time by a quarter from one minute to the next;
a pair, measured within seconds, moves far less):

- a 120-robot run (hexagon-120; ``run_scenario``): served live as fast as it runs, at the
  default 30 frames a second of wall time, to one WebSocket client in its own process (as
  Foxglove is), and its MCAP file written (what ``run --live --record`` does); the two apart
  (live alone; the MCAP of the result, ``write_mcap``); and every frame sent
  (``max_rate=None``, no target: what a client asking for everything costs);
- the same as commands, what a user waits for: ``polyform run hexagon-120 -q`` against
  ``... --live 0 --live-speed 0 --record FILE.mcap`` (each a fresh process);
- a 7-robot flight (crazyflie-7, the kinematic body; ``fly``): served live (its drones and
  every setpoint against the position flown) and recorded; the same as commands (``polyform
  fly crazyflie-7 -q`` against ``... --live 0 --live-speed 0 --record FILE.mcap``); with
  ``--crazyflow``, the same flown in crazyflow's physics (about 15 s a flight).

    python benchmarks/bench_live.py
    SCIPY_ARRAY_API=1 python benchmarks/bench_live.py --crazyflow --repeats 3 --json

Prints CPU seconds of this process (all its threads: the run, the server's and the MCAP
writer's; the client's process is not counted) and of the commands' processes, medians, and
each cost with its quartiles; ``--json`` adds the wall times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from polyformation.io.scenario import load_scenario
from polyformation.runtime.flight import fly
from polyformation.sim.simulation import run_scenario
from polyformation.viz.live import LiveView
from polyformation.viz.record import write_mcap

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def _client(port, ready, stop, out) -> None:
    """A Foxglove client in its own process (as Foxglove is): subscribes, decodes, counts."""
    from foxglove_client import Client  # the tests' Foxglove WebSocket client

    c = Client(port)
    ready.set()
    stop.wait(600)
    out.put(len(c.got.get("/robots", [])))
    c.close()


def _served(sc, go, max_rate=30.0, flight=False, record=None):
    """``go(progress)`` served live to a client in its own process (and its result recorded
    to ``record``, if given): the CPU seconds and the frames the client got."""
    import multiprocessing as mp

    view = LiveView(sc, port=0, speed=0, max_rate=max_rate, flight=flight)
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(target=_client, args=(view.port, ready, stop, out), daemon=True)
    proc.start()
    try:
        ready.wait(60)
        time.sleep(0.5)
        t, c = time.perf_counter(), time.process_time()
        res = go(view.progress(None))
        view.finish(res)
        if record is not None:
            write_mcap(res, record)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        time.sleep(1.0)
        stop.set()
        WALL.append(wall)
        return cpu, out.get(timeout=60)
    finally:
        proc.join(30)
        view.close()


#: the wall times of the last measurement of each kind, in order (for ``--json``)
WALL: list = []


def _timed(fn) -> float:
    """CPU seconds of this process that ``fn()`` takes (its wall time goes to ``WALL``)."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    WALL.append(time.perf_counter() - t)
    return time.process_time() - c


def _command(args) -> float:
    """CPU seconds of ``polyform ARGS`` (user and system, the child's), its wall to ``WALL``."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "polyformation", *args], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    WALL.append(time.perf_counter() - t)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _pair(k: int, alone, costly) -> tuple[float, float]:
    """``alone()`` and ``costly()`` (each returning CPU seconds) in turn first on odd ``k``."""
    if k % 2:
        b = costly()
        return alone(), b
    a = alone()
    return a, costly()


def _cost(pairs) -> dict:
    """The median of the pairs' ratios less one, and its quartiles."""
    r = np.array([b / a - 1 for a, b in pairs])
    return {"cost": round(float(np.median(r)), 4), "q1": round(float(np.percentile(r, 25)), 4),
            "q3": round(float(np.percentile(r, 75)), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--crazyflow", action="store_true", help="also a flight in crazyflow")
    a = ap.parse_args()
    sc, fsc = load_scenario("hexagon-120"), load_scenario("crazyflie-7")
    res = run_scenario(sc)  # warm up (and the frames it keeps)
    fly(fsc)
    tmp = Path(tempfile.mkdtemp())
    out = tmp / "run.mcap"
    if a.crazyflow:
        fly(fsc, backend="crazyflow")  # (its compile)
    run = lambda: _timed(lambda: run_scenario(sc))  # noqa: E731
    flight = lambda: _timed(lambda: fly(fsc))  # noqa: E731
    command = lambda: _command(["run", "hexagon-120", "-q"])  # noqa: E731
    pairs = {k: [] for k in ("live_record", "live", "record", "live_every_frame", "command",
                             "flight", "fly_command", "crazyflow")}
    got = {}

    def served(key, scenario, go, **kw):
        def f():
            cpu, got[key] = _served(scenario, go, **kw)
            return cpu
        return f
    runs = lambda p: run_scenario(sc, progress=p)  # noqa: E731
    for k in range(a.repeats):
        pairs["live_record"].append(_pair(k, run, served("live", sc, runs, record=out)))
        pairs["live"].append(_pair(k, run, served("live", sc, runs)))
        pairs["record"].append(_pair(k, run, lambda: run() + _timed(lambda: write_mcap(res, out))))
        pairs["live_every_frame"].append(_pair(k, run, served("every", sc, runs, max_rate=None)))
        pairs["command"].append(_pair(k, command, lambda: _command(
            ["run", "hexagon-120", "-q", "--live", "0", "--live-speed", "0", "--record",
             str(tmp / "cli.mcap")])))
        pairs["flight"].append(_pair(k, flight, served(
            "flight", fsc, lambda p: fly(fsc, progress=p), flight=True,
            record=tmp / "flight.mcap")))
        pairs["fly_command"].append(_pair(k, lambda: _command(["fly", "crazyflie-7", "-q"]),
                                          lambda: _command(
            ["fly", "crazyflie-7", "-q", "--live", "0", "--live-speed", "0", "--record",
             str(tmp / "fly.mcap")])))
        if a.crazyflow:
            pairs["crazyflow"].append(_pair(k, lambda: _timed(
                lambda: fly(fsc, backend="crazyflow")), served(
                "crazyflow", fsc, lambda p: fly(fsc, backend="crazyflow", progress=p),
                flight=True, record=tmp / "crazyflow.mcap")))
    row = {"robots": sc.robots, "frames": int(res.time.size), "repeats": a.repeats,
           "unit": "cpu_s", "mcap_bytes": out.stat().st_size, "frames_received": got}
    for key, p in pairs.items():
        if p:
            row[key] = {"alone_s": round(float(np.median([x for x, _ in p])), 4),
                        "with_s": round(float(np.median([y for _, y in p])), 4), **_cost(p)}
    row["wall_s"] = [round(w, 3) for w in WALL]
    if a.json:
        print(json.dumps(row))
        return

    def line(label, key, what=""):
        r = row[key]
        print(f"  {label:<34} {r['alone_s']:7.3f} s -> {r['with_s']:7.3f} s  "
              f"{100 * r['cost']:+5.1f} % (quartiles {100 * r['q1']:+.1f} to "
              f"{100 * r['q3']:+.1f} %){what}")
    print(f"hexagon-120: {row['robots']} robots, {row['frames']} frames; CPU seconds, medians "
          f"of {a.repeats} pairs (alone -> with)")
    line("live (30 frames/s) and record", "live_record",
         f"; the client got {got['live']} frames")
    line("live alone", "live")
    line("the MCAP of the result alone", "record", f"; {row['mcap_bytes'] / 1e6:.1f} MB")
    line("live, every frame", "live_every_frame", f"; the client got {got['every']} frames")
    line("polyform run ... --live --record", "command")
    print("crazyflie-7 flight")
    line("kinematic body, live and record", "flight", f"; the client got {got['flight']} frames")
    line("polyform fly ... --live --record", "fly_command")
    if a.crazyflow:
        line("crazyflow, live and record", "crazyflow",
             f"; the client got {got['crazyflow']} frames")


if __name__ == "__main__":
    main()
