"""One small thread pool for GIL-releasing image work (OpenCV warps, decodes, rasters).

Shared by :mod:`rad2cli.sim.bev_codec`, :mod:`rad2cli.sim.raster` and the warp, so none
of them imports another for it. OpenCV is set to one internal thread in the pool's
workers, so the pool does not oversubscribe the cores; calls made from a pool thread run
inline (no nesting).
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

POOL_PREFIX = "bev-warp"
"""Name prefix of the pool's threads (the warp's historical name; nesting is detected by it)."""
_POOL: ThreadPoolExecutor | None = None
_POOL_THREADS = 0


def _pool(threads: int) -> ThreadPoolExecutor:
    global _POOL, _POOL_THREADS
    if _POOL is None or _POOL_THREADS != threads:
        if _POOL is not None:
            _POOL.shutdown(wait=True)
        _POOL = ThreadPoolExecutor(threads, thread_name_prefix=POOL_PREFIX, initializer=cv2.setNumThreads,
                                   initargs=(1,))
        _POOL_THREADS = threads
    return _POOL


def parallel_range(fn, n: int, threads: int = 2, min_per_thread: int = 2) -> None:
    """Run ``fn(lo, hi)`` over contiguous chunks of ``range(n)`` on the shared thread pool
    (inline when one chunk suffices). ``fn`` should spend its time in GIL-releasing code."""
    threads = max(1, min(int(threads), n // max(min_per_thread, 1)))
    if threads <= 1 or threading.current_thread().name.startswith(POOL_PREFIX):  # no nesting
        cv2.setNumThreads(1)
        fn(0, n)
        return
    edges = np.linspace(0, n, threads + 1).astype(int).tolist()
    futs = [_pool(threads).submit(fn, lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]
    for f in futs:
        f.result()
