"""What the live view and the recording cost (``viz.live``, ``viz.record``), measured in the
same process, alternating, medians of ``--repeats``:

- a 120-robot run (hexagon-120; ``run_scenario``): alone; served live as fast as it runs at
  the default 30 frames a second of wall time to one WebSocket client in its own process (as
  Foxglove is); every frame sent (``max_rate=None``); the MCAP file of the result
  (``write_mcap``, what ``run --record`` writes after the run); and live plus record;
- the same as commands, what a user waits for: ``polyform run hexagon-120 -q`` against
  ``... --live 0 --live-speed 0 --record FILE.mcap`` (each a fresh process);
- a 7-robot flight (crazyflie-7, the kinematic body; ``fly``): alone, and served live (its
  drones and every setpoint against the position flown) plus its recording; with
  ``--crazyflow``, the same flown in crazyflow's physics (about 15 s a flight).

    python benchmarks/bench_live.py
    SCIPY_ARRAY_API=1 python benchmarks/bench_live.py --crazyflow --repeats 3 --json

Prints the seconds of each and their cost over the run alone, in CPU seconds of this process
(all its threads: the run, the server's and the MCAP writer's; the client's process is not
counted), which a shared machine disturbs far less than wall time; the wall times are in
``--json``.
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
    to ``record``, if given): the wall time and the frames the client got."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--crazyflow", action="store_true", help="also a flight in crazyflow")
    a = ap.parse_args()
    sc, fsc = load_scenario("hexagon-120"), load_scenario("crazyflie-7")
    res = run_scenario(sc)  # warm up (and the frames it keeps)
    fly(fsc)
    tmp = Path(tempfile.mkdtemp())
    out = tmp / "run.mcap"
    keys = ("run", "live", "live_every_frame", "record", "live_record", "command",
            "command_live_record", "flight", "flight_live_record", "crazyflow",
            "crazyflow_live_record")
    if a.crazyflow:
        fly(fsc, backend="crazyflow")  # (its compile)
    times = {k: [] for k in keys}
    got = {}
    for _ in range(a.repeats):
        times["run"].append(_timed(lambda: run_scenario(sc)))
        wall, got["live"] = _served(sc, lambda p: run_scenario(sc, progress=p))
        times["live"].append(wall)
        wall, got["every"] = _served(sc, lambda p: run_scenario(sc, progress=p), None)
        times["live_every_frame"].append(wall)
        times["record"].append(_timed(lambda: write_mcap(res, out)))
        wall, _ = _served(sc, lambda p: run_scenario(sc, progress=p), record=out)
        times["live_record"].append(wall)
        times["command"].append(_command(["run", "hexagon-120", "-q"]))
        times["command_live_record"].append(_command(
            ["run", "hexagon-120", "-q", "--live", "0", "--live-speed", "0", "--record",
             str(tmp / "cli.mcap")]))
        times["flight"].append(_timed(lambda: fly(fsc)))
        wall, got["flight"] = _served(fsc, lambda p: fly(fsc, progress=p), flight=True,
                                      record=tmp / "flight.mcap")
        times["flight_live_record"].append(wall)
        if a.crazyflow:
            times["crazyflow"].append(_timed(lambda: fly(fsc, backend="crazyflow")))
            wall, got["crazyflow"] = _served(
                fsc, lambda p: fly(fsc, backend="crazyflow", progress=p), flight=True,
                record=tmp / "crazyflow.mcap")
            times["crazyflow_live_record"].append(wall)
    med = {k: float(np.median(v)) for k, v in times.items() if v}

    def cost(k, base):
        return round(med[k] / med[base] - 1, 3)
    row = {"robots": sc.robots, "frames": int(res.time.size),
           **{f"{k}_s": round(v, 3) for k, v in med.items()},
           "live_cost": cost("live", "run"), "live_every_frame_cost": cost("live_every_frame", "run"),
           "record_cost": round(med["record"] / med["run"], 3),
           "live_record_cost": cost("live_record", "run"),
           "command_live_record_cost": cost("command_live_record", "command"),
           "flight_live_record_cost": cost("flight_live_record", "flight"),
           **({"crazyflow_live_record_cost": cost("crazyflow_live_record", "crazyflow")}
              if a.crazyflow else {}),
           "mcap_bytes": out.stat().st_size, "frames_received": got, "unit": "cpu_s",
           "wall_s": [round(w, 3) for w in WALL]}
    if a.json:
        print(json.dumps(row))
        return
    pc = lambda k: f"{100 * row[k]:+.1f} %"  # noqa: E731
    print(f"hexagon-120: {row['robots']} robots, {row['frames']} frames (CPU seconds of the "
          f"process, medians of {a.repeats})")
    print(f"  run alone                  {med['run']:.3f} s")
    print(f"  live, 30 frames/s          {med['live']:.3f} s ({pc('live_cost')}; "
          f"the client got {got['live']} frames)")
    print(f"  live, every frame          {med['live_every_frame']:.3f} s "
          f"({pc('live_every_frame_cost')}; the client got {got['every']} frames)")
    print(f"  MCAP of the result         {med['record']:.3f} s "
          f"({100 * row['record_cost']:.1f} % of the run; {row['mcap_bytes'] / 1e6:.1f} MB)")
    print(f"  live and record            {med['live_record']:.3f} s ({pc('live_record_cost')})")
    print(f"  polyform run               {med['command']:.3f} s")
    print(f"  ... --live --record        {med['command_live_record']:.3f} s "
          f"({pc('command_live_record_cost')})")
    print("crazyflie-7 flight (kinematic body)")
    print(f"  flight alone               {med['flight']:.3f} s")
    print(f"  live and record            {med['flight_live_record']:.3f} s "
          f"({pc('flight_live_record_cost')}; the client got {got['flight']} frames)")
    if a.crazyflow:
        print("crazyflie-7 flight (crazyflow)")
        print(f"  flight alone               {med['crazyflow']:.3f} s")
        print(f"  live and record            {med['crazyflow_live_record']:.3f} s "
              f"({pc('crazyflow_live_record_cost')}; the client got {got['crazyflow']} frames)")


if __name__ == "__main__":
    main()
