"""Pretraining sample building: reference rasters of (clip, step) samples per second. Prints JSON.

    python benchmarks/sample_building.py [--clips 30] [--every 5] [--threads 1 2] [--repeats 3]

Synthetic clips (generated in memory, seeded) are packed once; then, for every clip, the
reference rasters of every ``every``-th step are built in the planar layout the warp
reads (``build_samples(..., cache=True)``, what the old pretraining did up front), and
(current code) in training's access pattern: batches of 64 random samples, one or two
steps per clip, rasterised lazily by :meth:`~rad2cli.engine.samples.SampleSet.reference`.
Median of ``--repeats`` runs.

Before/after: ``--compare OLD`` (a folder holding an older ``rad2cli`` package, e.g.
``git archive <commit> rad2cli | tar -x -C OLD``) runs the measurement in subprocesses,
alternating old and current code ``--rounds`` times (a shared CPU's load drifts), and
reports median [min, max] over the rounds and the ratios of medians. The old
``build_samples`` had no ``cache`` argument and always cached: pretraining built every
sample up front, so its draw path is compared with that. Also reports ``rasterize_steps``
alone, per thread count. ``build_samples`` includes packing the clips
(:func:`~rad2cli.sim.scene.pack_scenes`), which the draw path does once per chunk of clips.

For stable CPU timings set MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=30)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compare", type=Path, default=None, help="folder with the old rad2cli package")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    if a.compare is not None:
        return compare(a)

    import rad2cli
    from rad2cli.data.sources.synthetic import generate
    from rad2cli.engine.samples import build_samples
    from rad2cli.sim import bev
    from rad2cli.sim.scene import pack_scenes

    clips = list(generate(a.clips, a.seed))
    has_cache = "cache" in inspect.signature(build_samples).parameters
    kw = {"cache": True} if has_cache else {}
    build_samples(clips[:2], a.every, **kw)  # warm-up (imports, thread pool)

    def timed(fn) -> tuple[float, object]:
        out, res = [], None
        for _ in range(a.repeats):
            t = time.perf_counter()
            res = fn()
            out.append(time.perf_counter() - t)
        return statistics.median(out), res

    t_build, ss = timed(lambda: build_samples(clips, a.every, **kw))
    n = len(ss)
    scene = pack_scenes(clips)
    steps = [ss.step[ss.scene_idx == s] for s in range(scene.num_clips)]
    raster = {}
    threaded = "threads" in inspect.signature(bev.rasterize_steps).parameters
    for th in (a.threads if threaded else [1]):
        extra = {"threads": th} if threaded else {}
        t, _ = timed(lambda: [bev.rasterize_steps(scene, s, st, scene.ego_log[s, st], **extra)
                              for s, st in enumerate(steps) if len(st)])
        raster[str(th)] = round(n / t, 1)
    draw_path = None
    if has_cache:  # training's access pattern: batches of 64 random samples of the clips (lazy rasters)
        lazy = build_samples(clips, a.every)
        order = np.random.default_rng(0).permutation(len(lazy))
        batches = [order[lo:lo + 64] for lo in range(0, len(order) - 63, 64)]
        t, _ = timed(lambda: [lazy.reference(b) for b in batches])
        draw_path = round(64 * len(batches) / t, 1)
    print(json.dumps({
        "benchmark": "sample_building",
        "code": os.path.dirname(rad2cli.__file__),
        "lazy_samples": has_cache,
        "clips": a.clips,
        "every": a.every,
        "samples": n,
        "build_samples_per_s": round(n / t_build, 1),
        "rasterize_steps_samples_per_s_by_threads": raster,
        "draw_path_samples_per_s": draw_path,
        "raster_bytes_per_sample": int(np.prod(ss.bev.shape[1:])) if ss.bev is not None else None,
        "malloc_env_set": "MALLOC_MMAP_THRESHOLD_" in os.environ,
    }, indent=1))


def compare(a) -> None:
    """Alternate old and current code in subprocesses; medians and the speed-up."""
    here = str(Path(__file__).resolve().parents[1])
    args = [sys.executable, __file__, "--clips", str(a.clips), "--every", str(a.every), "--seed", str(a.seed),
            "--repeats", str(a.repeats), "--threads", *map(str, a.threads)]
    res = {"before": [], "after": []}
    for _ in range(a.rounds):
        for tag, path in (("before", str(a.compare.resolve())), ("after", here)):
            env = {**os.environ, "PYTHONPATH": path}
            out = subprocess.run(args, env=env, capture_output=True, text=True, check=True).stdout
            res[tag].append(json.loads(out))

    def spread(tag, key, th=None):  # median [min, max] over the rounds (None where the code lacks the path)
        vals = [r[key] if th is None else r[key].get(th) for r in res[tag]]
        return None if None in vals else [statistics.median(vals), min(vals), max(vals)]

    by_threads = "rasterize_steps_samples_per_s_by_threads"
    metrics = {"build": ("build_samples_per_s",), "draw": ("draw_path_samples_per_s",)}
    metrics.update({f"rasterize_{th}": (by_threads, th) for th in res["after"][0][by_threads]})
    table = {f"{tag}_{name}_samples_per_s": spread(tag, *m) for name, m in metrics.items() for tag in ("before", "after")}

    def ratio(new, old):
        return None if new is None or old is None else round(new[0] / old[0], 2)

    # old code without lazy draws built every sample up front: its draw path is build_samples
    before_draw = table["before_draw_samples_per_s"] or table["before_build_samples_per_s"]
    print(json.dumps({
        "benchmark": "sample_building",
        "samples": res["after"][0]["samples"],
        "rounds": a.rounds,
        "speedup": ratio(table["after_build_samples_per_s"], table["before_build_samples_per_s"]),
        "speedup_rasterize_1_thread": ratio(table["after_rasterize_1_samples_per_s"],
                                            table["before_rasterize_1_samples_per_s"]),
        "speedup_draw_path": ratio(table["after_draw_samples_per_s"], before_draw),
        "median_min_max": table,
        "runs": res,
    }, indent=1))


if __name__ == "__main__":
    main()
