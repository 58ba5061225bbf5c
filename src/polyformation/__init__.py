"""polyformation: self-organized polygon formation of robot swarms by distributed estimation.

Implements Yang, Xiao, Lyu, Zhou and Fang, "Self-organized Polygon Formation Control based on
Distributed Estimation" (IEEE Trans. Industrial Electronics): the chain-size estimators
(Theorem 2, Theorem 4 corrected and as printed), the exact stability analysis, and a vectorized
ring engine that runs both phases.

Examples
--------
>>> import polyformation as pf
>>> res = pf.run("triangle-7")
>>> res.summary()["formation_converged_step"] is not None
True
"""

from ._version import __version__  # noqa: E402
from .errors import InputError, PolyformError, UnstableError  # noqa: E402
from .io.scenario import Scenario, load_scenario  # noqa: E402
from .model.analysis import check_ring, stability_report  # noqa: E402
from .model.ring import Ring  # noqa: E402
from .sim.engine import run_estimation  # noqa: E402
from .sim.formation_phase import run_formation  # noqa: E402
from .runtime.flight import FlightResult, fly  # noqa: E402
from .sim.simulation import RunResult, load_run, run_scenario  # noqa: E402

run = run_scenario
load = load_run

__all__ = [
    "__version__",
    "Ring",
    "Scenario",
    "RunResult",
    "FlightResult",
    "fly",
    "InputError",
    "PolyformError",
    "UnstableError",
    "check_ring",
    "stability_report",
    "run_estimation",
    "run_formation",
    "load_scenario",
    "run_scenario",
    "run",
    "load",
    "load_run",
]
