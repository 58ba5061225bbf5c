"""Where the compiled mission kernel and the compiled stopping rule spend their time.

    python benchmarks/bench_kernel_parts.py

Prints, each the median of 3 after a warm-up:

- how much faster a loop that is the same on every thread (a multiply-add over rows that
  each stay in one core's cache) runs on all threads than on one: the most a kernel's threads
  can give on this machine;
- the kernel's random numbers: ns per uniform and per normal number (one core);
- the mission kernel on 200 hexagon-shaped rings of 120 robots under noise and loss
  (``polyform bench --mission``'s formation case): robot-steps/s on one thread and on all;
- a normal number's parts (one thread, rows of 120 robots by 8 lanes as the kernel draws
  them): the hash alone, the ziggurat's common case, the whole draw with its rare branch;
  and a row of uniform numbers drawn the kernel's way (scalar) against a flat loop that
  LLVM vectorizes;
- the floor that the random numbers set on that case: the rows of random numbers the kernel
  draws for it (two uniform and four normal numbers a robot-step, drawn by the kernel's own
  ``_uniform_rows`` and ``_normal_rows`` in its groups of lanes, on all threads) and nothing
  else, against the mission engine's NumPy backend on the same case and 30 times that rate;
- an estimation batch of 1000 rings of 120 robots (fused engine, 2500 steps): the whole run
  with the stopping rule in the stepping kernel (the engine's way for a batch without
  history), and with the rule outside it (``stop_rule_steps`` on the measured ratios, the
  way of a run with history), with the share of the rule in the latter.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from polyformation.sim import engine
from polyformation.sim import counter_rng as rng
from polyformation.sim import fused_mission as fm
from polyformation.studies import bench

u64 = numba.uint64


@numba.njit
def _uniforms(N):
    s, base = 0.0, rng._base(u64(1), u64(2), u64(3))
    for c in range(N):
        s += rng._uni(base, u64(c))
    return s


@numba.njit
def _normals(N):
    s, base = 0.0, rng._base(u64(1), u64(2), u64(3))
    for c in range(N):
        s += rng._normal(base, u64(c))
    return s


@numba.njit(parallel=True)
def _random_rows(groups, n, steps):
    """Only the random numbers of the mission kernel's formation under noise and loss: per
    instant and group of ``fm._W`` lanes, the two rows of uniform numbers (loss) and the four
    rows of normal numbers (velocity noise) it draws, by its own functions."""
    total = 0.0
    for g in numba.prange(groups):
        RU, RN = np.zeros((2, n, fm._W)), np.zeros((4, n, fm._W))
        slow = np.zeros((n, fm._W), dtype=np.bool_)
        bases = np.zeros(fm._W, dtype=np.uint64)
        for k in range(steps):
            for w in range(fm._W):
                bases[w] = rng._base(u64(0), u64(k), u64(g * fm._W + w))
            fm._uniform_rows(bases, n, 0, RU, 0)
            fm._uniform_rows(bases, n, 1, RU, 1)
            for j in range(4):
                fm._normal_rows(bases, n, 2 + j, RN, j, slow)
        total += RU[1, n - 1, 0] + RN[3, n - 1, 0]
    return total


@numba.njit
def _hash_rows(bases, n, c_off, out, j, slow):
    """The hash of each number of a row of normal numbers, and nothing else."""
    for i in range(n):
        c = u64(i * rng._STREAMS + c_off)
        for w in range(out.shape[2]):
            out[j, i, w] = float(rng._draw(bases[w], c) >> u64(11))


@numba.njit
def _common_rows(bases, n, c_off, out, j, slow):
    """``fm._normal_rows`` without its rare branch (not the normal numbers, only their
    common case's cost)."""
    for i in range(n):
        c = u64(i * rng._STREAMS + c_off)
        for w in range(out.shape[2]):
            hz, iz = rng._zig_bits(rng._draw(bases[w], c))
            out[j, i, w] = hz * rng._WN[iz]
            slow[i, w] = not abs(hz) < rng._KN[iz]


@numba.njit
def _flat_uniforms(bases, n, c_off, out, j, slow):
    """``fm._uniform_rows`` as one flat loop over precomputed bases and counters, which LLVM
    vectorizes (AVX-512 ``vpmullq`` for the hash's multiplies)."""
    o = out[j].reshape(-1)
    L = out.shape[2]
    bb, cc = np.empty(n * L, np.uint64), np.empty(n * L, np.uint64)
    for i in range(n):
        for w in range(L):
            bb[i * L + w], cc[i * L + w] = bases[w], u64(i * rng._STREAMS + c_off)
    for e in range(n * L):
        o[e] = rng._uni(bb[e], cc[e])


@numba.njit
def _rows_of(kind, bases, n, out, slow, reps):
    for r in range(reps):
        c = 2 + (r & 3) + 16 * r
        if kind == 0:
            _hash_rows(bases, n, c, out, 0, slow)
        elif kind == 1:
            _common_rows(bases, n, c, out, 0, slow)
        elif kind == 2:
            fm._normal_rows(bases, n, c, out, 0, slow)
        elif kind == 3:
            fm._uniform_rows(bases, n, c, out, 0)
        else:
            _flat_uniforms(bases, n, c, out, 0, slow)


def _number_parts() -> None:
    """ns per number of the parts of the kernel's rows of random numbers, on one thread,
    timed in turns (7 rounds, medians)."""
    n, reps = 120, 20_000
    bases = np.array([rng._base(u64(7), u64(3), u64(b)) for b in range(fm._W)], dtype=np.uint64)
    out, slow = np.zeros((1, n, fm._W)), np.zeros((n, fm._W), dtype=np.bool_)
    names = ("hash", "common case", "whole normal", "uniform (kernel)", "uniform (flat)")
    times = {k: [] for k in range(len(names))}
    for k in times:
        _rows_of(k, bases, n, out, slow, 2)
    for _ in range(7):
        for k in times:
            t0 = time.process_time()
            _rows_of(k, bases, n, out, slow, reps)
            times[k].append((time.process_time() - t0) / (reps * n * fm._W) * 1e9)
    print("random numbers, ns a number on one thread: " + ", ".join(
        f"{name} {np.median(times[k]):.2f}" for k, name in enumerate(names)))


@numba.njit(parallel=True)
def _streams(A, reps):
    """A multiply-add over rows that each stay in one core's cache: what the machine's
    cores can add up to when each has its own work."""
    for g in numba.prange(A.shape[0]):
        a = A[g]
        for _ in range(reps):
            for i in range(a.size):
                a[i] = a[i] * 0.999 + 0.001
    return A


def median_time(fn, repeats=3):
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _random_floor(threads: int) -> None:
    """The random numbers alone against 30x the NumPy backend, on the bench's case."""
    steps = 208  # polyform bench --mission's steps
    work = 120 * 200 * steps
    numpy_rate = work / median_time(bench._runner("mission-numpy", "formation", 1, 120, 200,
                                                  steps))
    kernel_rate = work / median_time(bench._runner("mission-fused", "formation", 1, 120, 200,
                                                   steps))
    draw = work / median_time(lambda: _random_rows(200 // fm._W, 120, steps), repeats=5)
    print(f"random numbers alone (2 uniform, 4 normal a robot-step, {threads} threads): "
          f"{draw:.3g} robot-steps/s; the NumPy backend {numpy_rate:.3g}, 30x that "
          f"{30 * numpy_rate:.3g}; the kernel {kernel_rate:.3g} "
          f"({kernel_rate / numpy_rate:.1f}x)")


def main() -> None:
    N = 10_000_000
    print(f"uniform: {median_time(lambda: _uniforms(N)) / N * 1e9:.2f} ns, "
          f"normal: {median_time(lambda: _normals(N)) / N * 1e9:.2f} ns (one core)")
    threads = numba.get_num_threads()
    rows = np.ones((26, 40_000))  # 320 KB a row, as much as a group of the mission kernel
    scale = {}
    for n in (1, threads):
        numba.set_num_threads(n)
        scale[n] = median_time(lambda: _streams(rows, 200), repeats=5)
    numba.set_num_threads(threads)
    print(f"the machine: a vectorized loop over rows in cache runs {scale[1] / scale[threads]:.2f}x"
          f" as fast on {threads} threads as on 1")
    case = ("mission-fused", "formation", 1, 120, 200, 2000)
    once = bench._runner(*case)
    work = 120 * 200 * 2000
    rates = {}
    for n in (1, threads):
        numba.set_num_threads(n)
        rates[n] = work / median_time(once)
    numba.set_num_threads(threads)
    print(f"mission kernel, noise and loss: {rates[1]:.3g} robot-steps/s on 1 thread, "
          f"{rates[threads]:.3g} on {threads} ({rates[threads] / rates[1]:.2f}x)")
    numba.set_num_threads(1)
    _number_parts()
    numba.set_num_threads(threads)
    _random_floor(threads)
    est = bench._runner("fused", "estimation", 1, 120, 1000, 2500)
    spent = []
    real = fm.stop_rule_steps
    outside = engine._FusedEstimation.ruled_until

    def timed_rule(*a, **k):
        t0 = time.perf_counter()
        out = real(*a, **k)
        spent.append(time.perf_counter() - t0)
        return out

    def rule_outside():
        engine._FusedEstimation.ruled_until = lambda self, books: 0
        fm.stop_rule_steps = timed_rule
        try:
            est()
        finally:
            engine._FusedEstimation.ruled_until = outside
            fm.stop_rule_steps = real

    est()
    rule_outside()
    inside_t, outside_t, rules = [], [], []
    for _ in range(5):  # in turns, so that a drifting machine shifts both alike
        t0 = time.perf_counter()
        est()
        inside_t.append(time.perf_counter() - t0)
        spent.clear()
        t0 = time.perf_counter()
        rule_outside()
        outside_t.append(time.perf_counter() - t0)
        rules.append(sum(spent))
    print(f"estimation batch 1000 x 120, 2500 steps: {np.median(inside_t):.2f} s with the "
          f"stopping rule in the stepping kernel; {np.median(outside_t):.2f} s with it "
          f"outside (stop_rule_steps on the ratios), of which the rule "
          f"{np.median(rules):.2f} s")

if __name__ == "__main__":
    main()
