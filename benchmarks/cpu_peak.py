"""This CPU's float32 arithmetic peak, measured; prints one JSON object.

The physical limit of any float32 model on this machine: a compiled loop of independent
fused multiply-adds, vectorised by LLVM to the widest SIMD the CPU has, run on
``--threads`` threads at once. Nothing that does float32 arithmetic can run faster; a
large matmul in a library that uses the CPU's widest path (oneDNN) reaches 80-95 % of it.
``generator_throughput.py`` and ``rl_throughput.py`` quote their targets against it.

The loop is timed with 64, 128 and 256 float32 accumulators per thread and the fastest is
the peak: a core with two 512-bit FMA pipes and a 4-cycle latency needs 8 independent
AVX-512 chains (128 floats) to fill them, while 256 would spill AVX2's 16 registers. Until
2026-12-24 the loop had 64 only, which is half the peak of the AMD EPYC (Zen 5) machines
of this kind (one thread, 2026-12-24: 99.6 against 201.0 GFLOP/s). Every "share of the FMA peak" quoted
before then is twice the true share on those machines; ``fma_peak_64_lanes_gflop_per_s``
keeps the old figure for comparison.

    .venv/bin/python benchmarks/cpu_peak.py [--threads 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numba
import numpy as np

LANES = (64, 128, 256)
"""float32 accumulators per thread that are tried (AVX-512: 4, 8, 16 registers)."""


def _make_loop(lanes: int):
    """The FMA loop with ``lanes`` accumulators (a compile-time constant of its own)."""

    @numba.njit(fastmath=True, parallel=True)
    def loop(acc: np.ndarray, n: int) -> None:
        """acc (threads, lanes) float32: n rounds of acc = acc·a + b on every element, one
        row per thread; a and b keep the values bounded so the loop cannot be folded."""
        a, b = np.float32(0.999), np.float32(0.001)
        for t in numba.prange(acc.shape[0]):
            row = acc[t].copy()
            for _ in range(n):
                for j in range(lanes):
                    row[j] = row[j] * a + b
            acc[t] = row

    return loop


_LOOPS: dict[int, object] = {}


def fma_gflop_per_s(threads: int, lanes: int, repeats: int = 5, flops_per_thread: float = 2.56e8) -> float:
    """Median float32 GFLOP/s (an FMA counts 2) of the loop with ``lanes`` accumulators."""
    numba.set_num_threads(threads)
    loop = _LOOPS.setdefault(lanes, _make_loop(lanes))
    acc = np.ones((threads, lanes), np.float32)
    loop(acc, 10)  # compile
    rounds = int(flops_per_thread / (2 * lanes))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        loop(acc, rounds)
        times.append(time.perf_counter() - t0)
    if not np.isfinite(acc).all():
        raise RuntimeError("FMA loop diverged")
    return 2 * threads * lanes * rounds / statistics.median(times) / 1e9


def fma_by_lanes(threads: int = 2, repeats: int = 5) -> dict[int, float]:
    """GFLOP/s of the loop with each accumulator count of :data:`LANES`."""
    return {lanes: fma_gflop_per_s(threads, lanes, repeats) for lanes in LANES}


def fma_peak_gflop_per_s(threads: int = 2, repeats: int = 5) -> float:
    """This CPU's float32 FMA peak on ``threads`` threads: the fastest of :data:`LANES`."""
    return max(fma_by_lanes(threads, repeats).values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    by_lanes = fma_by_lanes(args.threads, args.repeats)
    one = fma_peak_gflop_per_s(1, args.repeats)
    print(json.dumps({"cpus": os.cpu_count(), "threads": args.threads,
                      "fma_peak_gflop_per_s": round(max(by_lanes.values()), 1),
                      "fma_peak_one_thread_gflop_per_s": round(one, 1),
                      "fma_peak_64_lanes_gflop_per_s": round(by_lanes[64], 1),
                      "by_lanes_gflop_per_s": {str(k): round(v, 1) for k, v in by_lanes.items()},
                      "load_average_1min": round(os.getloadavg()[0], 2)}, indent=1))


if __name__ == "__main__":
    main()
