"""Studies built on the executors: the paper's reproduction, the robustness report, parameter
sweeps and the benchmarks behind ``polyform bench``."""
