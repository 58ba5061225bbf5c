"""What the live view and the recording cost a run (``viz.live``, ``viz.record``), measured in
the same process, alternating, medians of ``--repeats``:

- the run alone (``run_scenario``, its default frames);
- the run served live as fast as it runs, every frame sent (``max_rate=None``) to one
  WebSocket client in its own process (as Foxglove is), and at the default 30 frames a
  second of wall time;
- the MCAP file of the result (``write_mcap``), which ``run --record`` writes after the run.

    python benchmarks/bench_live.py                       # hexagon-120
    python benchmarks/bench_live.py --scenario triangle-7 --repeats 5

Prints the seconds of each and their cost over the run alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from polyformation.io.scenario import load_scenario
from polyformation.sim.simulation import run_scenario
from polyformation.viz.live import LiveView
from polyformation.viz.record import write_mcap

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def _client(port, ready, stop, out) -> None:
    """A Foxglove client in its own process (as Foxglove is): subscribes, decodes, counts."""
    from test_live import Client  # the tests' Foxglove WebSocket client

    c = Client(port)
    ready.set()
    stop.wait(600)
    out.put(len(c.got.get("/robots", [])))
    c.close()


def _live(sc, max_rate):
    import multiprocessing as mp

    view = LiveView(sc, port=0, speed=0, max_rate=max_rate)
    ctx = mp.get_context("spawn")
    ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
    proc = ctx.Process(target=_client, args=(view.port, ready, stop, out), daemon=True)
    proc.start()
    try:
        ready.wait(60)
        t = time.perf_counter()
        res = run_scenario(sc, progress=view.progress(None))
        view.finish(res)
        wall = time.perf_counter() - t
        time.sleep(1.0)
        stop.set()
        return wall, out.get(timeout=60)
    finally:
        proc.join(30)
        view.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="hexagon-120")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    res = run_scenario(sc)  # warm up (and the frames it keeps)
    times = {"run": [], "live_every_frame": [], "live_30hz": [], "record": []}
    out = Path(tempfile.mkdtemp()) / "run.mcap"
    for _ in range(a.repeats):
        t = time.perf_counter()
        res = run_scenario(sc)
        times["run"].append(time.perf_counter() - t)
        wall, got_every = _live(sc, None)
        times["live_every_frame"].append(wall)
        wall, got_30 = _live(sc, 30.0)
        times["live_30hz"].append(wall)
        t = time.perf_counter()
        write_mcap(res, out)
        times["record"].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    row = {"scenario": a.scenario, "robots": sc.robots, "frames": int(res.time.size),
           **{f"{k}_s": round(v, 3) for k, v in med.items()},
           "live_every_frame_cost": round(med["live_every_frame"] / med["run"] - 1, 3),
           "live_30hz_cost": round(med["live_30hz"] / med["run"] - 1, 3),
           "record_cost": round(med["record"] / med["run"], 3),
           "mcap_bytes": out.stat().st_size, "frames_received_every": got_every,
           "frames_received_30hz": got_30}
    if a.json:
        print(json.dumps(row))
        return
    print(f"{a.scenario}: {row['robots']} robots, {row['frames']} frames")
    print(f"  run alone             {med['run']:.3f} s")
    print(f"  live, every frame     {med['live_every_frame']:.3f} s "
          f"(+{100 * row['live_every_frame_cost']:.1f} %; the client got {got_every} frames)")
    print(f"  live, 30 frames/s     {med['live_30hz']:.3f} s "
          f"(+{100 * row['live_30hz_cost']:.1f} %; the client got {got_30} frames)")
    print(f"  MCAP of the result    {med['record']:.3f} s "
          f"({100 * row['record_cost']:.1f} % of the run; {row['mcap_bytes'] / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
