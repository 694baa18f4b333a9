"""BEV-Warp environment throughput (planner excluded). Prints JSON.

Env-steps per second at B = 1, 16, 64, 256: the observation (reference BEV warp +
vector inputs) at each decision, the iLQR tracker, dynamics, collision, TTC, off-road
and progress. The trajectories fed in are the logged futures (computing them is
excluded from the timing, like a planner). Reference rasters are filled before timing
(they are computed once per clip and cached). Also: the warp's bandwidth as a fraction
of this machine's memcpy bandwidth.

    MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824 \
    python benchmarks/sim_throughput.py [--h-reuse 4] [--steps 40]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rad2cli.data.sources.synthetic import generate
from rad2cli.sim.env import BEVWarpEnv, EnvConfig
from rad2cli.sim.planners import extrapolate_invalid
from rad2cli.sim.scene import pack_scenes
from rad2cli.sim.warp import relative_transform, warp


def env_steps_per_s(scene, provider, B: int, h_reuse: int, steps: int, repeats: int = 3) -> dict:
    cfg = EnvConfig(h_reuse=h_reuse)
    idx = np.arange(B) % scene.num_clips
    best = None
    for _ in range(repeats):
        env = BEVWarpEnv(scene, idx, cfg, provider=provider)
        t_plan = 0.0
        done_steps = 0
        t0 = time.perf_counter()
        for _ in range(steps):
            p = env.plan_indices()
            if len(p):
                env.observe(p)
                tp = time.perf_counter()
                traj, mask = env.logged_future(p)
                traj = extrapolate_invalid(traj, mask)
                t_plan += time.perf_counter() - tp
                env.commit(p, traj)
            done_steps += int((~env.done).sum())
            env.advance()
            if env.done.all():
                break
        el = time.perf_counter() - t0 - t_plan
        rate = done_steps / el
        best = rate if best is None else max(best, rate)
    return {"B": B, "h_reuse": h_reuse, "env_steps_per_s": round(best, 1)}


def memcpy_bandwidth(nbytes: int = 256 << 20) -> float:
    a = np.ones(nbytes, np.uint8)
    b = np.empty_like(a)
    best = 1e9
    for _ in range(5):
        t = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t)
    return 2 * nbytes / best  # bytes read + written per second


def warp_bandwidth(B: int = 64, dtype=np.uint8, layout: str | None = None, repeats: int = 20) -> dict:
    """Best-of time of ``warp`` on random features (B, 8, 128, 128) in ``layout``: "planar"
    (B, 2, 128, 128, 4), what RasterProvider stores and the simulator warps (default for
    uint8), or "chw" (classic, e.g. float32 learned features; default otherwise); bytes
    read + written per second."""
    from rad2cli.sim.bev import to_planar

    layout = layout or ("planar" if np.dtype(dtype) == np.uint8 else "chw")
    rng = np.random.default_rng(0)
    ref = rng.integers(0, 255, size=(B, 8, 128, 128)).astype(dtype)
    if layout == "planar":
        ref = to_planar(ref)
    pose = np.zeros((B, 3))
    pose[:, 0] = rng.uniform(-3, 3, B)
    pose[:, 1] = rng.uniform(-3, 3, B)
    pose[:, 2] = rng.uniform(-0.17, 0.17, B)
    M = relative_transform(pose, np.zeros((B, 3)))
    warp(ref, M)
    best = 1e9
    for _ in range(repeats):
        t = time.perf_counter()
        warp(ref, M)
        best = min(best, time.perf_counter() - t)
    return {"B": B, "layout": layout, "dtype": np.dtype(dtype).name, "ms": round(best * 1e3, 2),
            "bytes_per_s": 2 * ref.nbytes / best}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h-reuse", type=int, nargs="*", default=[1, 4])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 16, 64, 256])
    ap.add_argument("--clips", type=int, default=16)
    a = ap.parse_args()
    clips = list(generate(a.clips, seed=1))
    scene = pack_scenes(clips)
    # fill the per-clip reference cache (once per clip, as in real use)
    warm = BEVWarpEnv(scene, np.arange(scene.num_clips), EnvConfig())
    for s in range(scene.num_clips):
        warm.provider.cache.clip(scene, s)
    rows = []
    for h in a.h_reuse:
        for B in a.batches:
            rows.append(env_steps_per_s(scene, warm.provider, B, h, a.steps))
    mem = memcpy_bandwidth()
    warps = [warp_bandwidth(64, np.uint8), warp_bandwidth(64, np.float32, "planar"), warp_bandwidth(64, np.float32, "chw")]
    for w in warps:
        w["fraction_of_memcpy"] = round(w.pop("bytes_per_s") / mem, 3)
    print(json.dumps({
        "benchmark": "sim_throughput",
        "env_steps": rows,
        "memcpy_bytes_per_s": round(mem),
        "warp": warps,
        "targets": {"env_steps_per_s_at_B64": 2000, "warp_fraction_of_memcpy": 0.25},
        "highway_fast_v0_steps_per_s_here": 30,
    }, indent=2))


if __name__ == "__main__":
    main()
