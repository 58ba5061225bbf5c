"""The yardstick of the swarm benchmark: a bare lockstep ring of robot processes that
forward one number, over the same Zenoh configuration and messages as a swarm."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from .launcher import _Launcher
from .swarm_result import _counters, _gather
from .swarm_setup import equal_chains
from .transport import require_zenoh

__all__ = ["run_bare_ring"]

def run_bare_ring(robots: int, steps: int, *, zenoh_config=None, timeout: float = 600.0,
                  router: str | None = None) -> dict:
    """A bare lockstep ring of ``robots`` processes over the same Zenoh configuration (and
    ``router``) and messages as a swarm, each forwarding a number: the yardstick of
    ``benchmarks/bench_swarm.py``. Returns the runtime's counters (``rounds_per_s``, ...).

    Examples
    --------
    >>> run_bare_ring(7, 1000)["processes"]  # doctest: +SKIP
    7
    """
    require_zenoh()
    sc = equal_chains(robots, 3)
    log_dir = Path(tempfile.mkdtemp(prefix="polyform-bare-"))
    spec = str(log_dir / "scenario.json")
    Path(spec).write_text(json.dumps(sc.model_dump(mode="json", exclude_none=True)))
    L = _Launcher(sc, spec, rate=None, faults=[], formation_steps=steps, key_file=None,
                  zenoh_config=zenoh_config, timeout=timeout, wait_timeout=10.0,
                  name=f"bare{os.getpid()}x{int(time.time() * 1e3) % 10**8}", log_dir=log_dir,
                  progress=None, bare=True, router=router)
    try:
        L.start()
        L.wait()
    finally:
        L.stop()
    try:
        logs = _gather(log_dir, list(L.procs))
        return {"processes": len(L.procs), **_counters(logs)}
    finally:
        shutil.rmtree(log_dir, ignore_errors=True)
