"""This CPU's float32 arithmetic peak, measured; prints one JSON object.

The physical limit of any float32 model on this machine: a compiled loop of independent
fused multiply-adds (64 float32 accumulators per thread, enough to hide the FMA latency
on every x86 core we know, vectorised by LLVM to the widest SIMD the CPU has), run on
``--threads`` threads at once. Nothing that does float32 arithmetic can run faster;
a large matmul reaches 80-95 % of it. ``generator_throughput.py`` and
``rl_throughput.py`` quote their targets against it.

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

_LANES = 64
"""float32 accumulators per thread (8 AVX2 registers, 4 AVX-512 ones)."""


@numba.njit(fastmath=True, parallel=True, cache=True)
def _fma_loop(acc: np.ndarray, n: int) -> None:
    """acc (threads, _LANES) float32: n rounds of acc = acc·a + b on every element, one
    row per thread; a and b keep the values bounded so the loop cannot be folded."""
    a, b = np.float32(0.999), np.float32(0.001)
    for t in numba.prange(acc.shape[0]):
        row = acc[t].copy()
        for _ in range(n):
            for j in range(_LANES):
                row[j] = row[j] * a + b
        acc[t] = row


def fma_peak_gflop_per_s(threads: int = 2, repeats: int = 5, rounds: int = 2_000_000) -> float:
    """Median float32 GFLOP/s (an FMA counts 2) of :func:`_fma_loop` on ``threads`` threads."""
    numba.set_num_threads(threads)
    acc = np.ones((threads, _LANES), np.float32)
    _fma_loop(acc, 10)  # compile / load from cache
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _fma_loop(acc, rounds)
        times.append(time.perf_counter() - t0)
    if not np.isfinite(acc).all():
        raise RuntimeError("FMA loop diverged")
    return 2 * threads * _LANES * rounds / statistics.median(times) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    peak = fma_peak_gflop_per_s(args.threads, args.repeats)
    one = fma_peak_gflop_per_s(1, args.repeats)
    print(json.dumps({"cpus": os.cpu_count(), "threads": args.threads,
                      "fma_peak_gflop_per_s": round(peak, 1), "fma_peak_one_thread_gflop_per_s": round(one, 1),
                      "load_average_1min": round(os.getloadavg()[0], 2)}, indent=1))


if __name__ == "__main__":
    main()
