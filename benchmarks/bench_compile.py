"""How long numba takes to compile the mission kernel on a fresh machine.

    python benchmarks/bench_compile.py

Runs, three times, a fresh Python process with an empty numba cache (``NUMBA_CACHE_DIR`` set
to a new temporary directory) that makes the first fused mission call: ``polyform bench
--mission``'s formation case on 4 runs for 20 steps. Prints each process's import time and
the time of that first call (the compile of the mission kernel and what it calls), and the
median of the latter.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

import numpy as np

_CHILD = """
import time
t0 = time.perf_counter()
from polyformation.studies import bench
once = bench._runner("mission-fused", "formation", 1, 120, 4, 20)
t1 = time.perf_counter()
once()
print(t1 - t0, time.perf_counter() - t1)
"""


def main() -> None:
    firsts = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                                 text=True, check=True, timeout=600).stdout
        imported, first = (float(x) for x in out.split())
        firsts.append(first)
        print(f"import {imported:.1f} s, first fused mission call (compile) {first:.1f} s")
    print(f"median first call on an empty numba cache: {np.median(firsts):.1f} s")


if __name__ == "__main__":
    main()
