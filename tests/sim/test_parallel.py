"""The shared thread pool: contiguous chunks covering the range once, inline when one chunk
suffices or when called from a pool thread."""

from __future__ import annotations

import threading

import pytest

from rad2cli.sim.parallel import POOL_PREFIX, parallel_range


def _calls(n, threads, min_per_thread=2, fn=None):
    got, lock = [], threading.Lock()

    def job(lo, hi):
        with lock:
            got.append((lo, hi, threading.current_thread().name))
        if fn is not None:
            fn()

    parallel_range(job, n, threads, min_per_thread)
    return sorted(got)


@pytest.mark.parametrize("n,threads,chunks", [(10, 2, [(0, 5), (5, 10)]), (10, 3, [(0, 3), (3, 6), (6, 10)]),
                                              (10, 8, [(0, 2), (2, 4), (4, 6), (6, 8), (8, 10)])])
def test_chunks_cover_the_range_once_on_the_pool(n, threads, chunks):
    got = _calls(n, threads)
    assert [(lo, hi) for lo, hi, _ in got] == chunks  # 10 // 2 = 5 chunks at most with 2 per thread
    assert all(name.startswith(POOL_PREFIX) for _, _, name in got)


def test_inline_when_one_chunk_suffices_or_nested():
    main = threading.current_thread().name
    assert _calls(3, 2) == [(0, 3, main)]  # 3 // 2 = 1 thread
    assert _calls(10, 1) == [(0, 10, main)]
    assert _calls(0, 4) == [(0, 0, main)]
    assert _calls(8, 2, min_per_thread=8) == [(0, 8, main)]
    inner = []
    _calls(4, 2, fn=lambda: inner.append(_calls(6, 2)))  # from a pool thread: no nesting
    assert len(inner) == 2 and all(len(c) == 1 and c[0][:2] == (0, 6) and c[0][2].startswith(POOL_PREFIX)
                                   for c in inner)


def test_errors_in_a_chunk_propagate():
    def job(lo, hi):
        if lo > 0:
            raise RuntimeError(f"chunk {lo}")

    with pytest.raises(RuntimeError, match="chunk 5"):
        parallel_range(job, 10, 2)
