"""BEV-Warp throughput vs this machine's memory bandwidth; prints one JSON object.

For B environments of C × H × W features (default raster: 8 × 128 × 128), times
``rad2cli.sim.warp.warp`` on the planar layout the simulator uses (RasterProvider's
(B, 2, H, W, 4)) and on the classic (B, C, H, W) layout, in uint8 and float32 (learned
features), the bytes it moves (read + write) per second, and the ratio to ``np.copyto``
bandwidth of a large buffer (targets at B = 64: uint8 ≥ 25 %, float32 ≥ 60 %). Also: the share of
the planar time spent rotating the velocity pair, rasterising one step of a hand-built
clip, and filling the reference cache for a whole clip vs every 4th step (h_reuse = 4).

    .venv/bin/python benchmarks/warp_bandwidth.py [--repeats 20] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


TARGETS = {"uint8": 0.25, "float32": 0.60}
"""Warp bandwidth targets at B = 64 as a fraction of memcpy, by dtype."""


def _median_time(fn, repeats: int) -> float:
    fn()  # warm up (thread pool, caches)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def memcpy_bandwidth(nbytes: int = 256 << 20, repeats: int = 5) -> float:
    """Bytes moved per second (read + write) by np.copyto of an ``nbytes`` buffer."""
    src = np.ones(nbytes, np.uint8)
    dst = np.empty_like(src)
    return 2 * nbytes / _median_time(lambda: np.copyto(dst, src), repeats)


def _demo_scene():
    from rad2cli.data.clip import Clip, MapElement
    from rad2cli.sim.scene import pack_scenes

    T, n = 50, 12
    t = np.arange(T) * 0.1
    rng = np.random.default_rng(0)
    x = np.concatenate([[10 * t], 10 * t + rng.uniform(-15, 45, (n, 1))])
    y = np.concatenate([[0 * t], rng.choice([-3.5, 0.0, 3.5], (n, 1)) + 0 * t])
    z = np.zeros_like(x)
    vx = np.full_like(x, 10.0)
    xs = np.linspace(-60, 300, 73)
    m = [MapElement(f"l{i}", "lane_center", xs, 0 * xs + yy) for i, yy in enumerate((-3.5, 0, 3.5))]
    m += [MapElement(f"b{i}", "lane_boundary", xs, 0 * xs + yy) for i, yy in enumerate((-1.75, 1.75))]
    m += [MapElement(f"e{i}", "road_edge", xs, 0 * xs + yy) for i, yy in enumerate((-5.25, 5.25))]
    m += [MapElement("r", "route", xs, 0 * xs),
          MapElement("d", "drivable_area", np.array([-60, 300, 300, -60.0]), np.array([-5.25, -5.25, 5.25, 5.25]))]
    clip = Clip("bench", "bench", "unknown", 0.1, "ego", np.array(["ego"] + [f"a{i}" for i in range(n)], object),
                np.array(["vehicle"] * (n + 1), object), x, y, z, vx, z.copy(), np.full_like(x, 4.5),
                np.full_like(x, 1.9), np.ones_like(x, bool), tuple(m))
    return pack_scenes([clip])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    from rad2cli.geometry import compose
    from rad2cli.sim.bev import RasterProvider, rasterize_steps, to_planar
    from rad2cli.sim.types import BEVConfig
    from rad2cli.sim.warp import relative_transform, warp

    cfg = BEVConfig()
    C, H, W = len(cfg.channels), cfg.height_px, cfg.width_px
    rng = np.random.default_rng(0)
    mem_bw = memcpy_bandwidth()
    rows = []
    for layout, dtype in (("planar", "uint8"), ("chw", "uint8"), ("planar", "float32"), ("chw", "float32")):
        for B in (1, 16, 64, 256):
            ref = (rng.random((B, C, H, W)) * 255).astype(dtype)
            if layout == "planar":
                ref = to_planar(ref)
            ref_pose = np.zeros((B, 3))
            pose = np.stack([rng.uniform(-3, 3, B), rng.uniform(-3, 3, B), np.deg2rad(rng.uniform(-10, 10, B))], -1)
            M = relative_transform(pose, ref_pose)
            t = _median_time(lambda: warp(ref, M, cfg, threads=args.threads), args.repeats)
            moved = 2 * ref.nbytes
            row = {"layout": layout, "dtype": dtype, "B": B, "ms": round(t * 1e3, 3),
                   "us_per_env": round(t * 1e6 / B, 2), "bytes_moved": moved, "GBps": round(moved / t / 1e9, 3),
                   "ratio_to_memcpy": round(moved / t / mem_bw, 4)}
            if layout == "planar" and dtype == "uint8" and B == 64:
                t0 = _median_time(lambda: warp(ref, M, cfg, threads=args.threads, rotate_vectors=False), args.repeats)
                row["ms_without_velocity_rotation"] = round(t0 * 1e3, 3)
            rows.append(row)

    scene = _demo_scene()
    T = int(scene.num_steps[0])
    poses = compose(scene.ego_log[0, :T], np.array([1.0, 0.5, 0.05]))
    t_raster = _median_time(lambda: rasterize_steps(scene, 0, np.arange(T), poses, cfg), 3) / T
    prov = RasterProvider(cfg)
    t_cache = _median_time(lambda: (prov.cache.clear(), prov.reference(scene, 0, np.arange(T))), 3)
    t_lazy = _median_time(lambda: (prov.cache.clear(), prov.reference(scene, 0, np.arange(0, T, 4))), 3)

    at64 = {f"{r['layout']}/{r['dtype']}": r["ratio_to_memcpy"] for r in rows if r["B"] == 64}
    print(json.dumps({
        "machine": {"cpus": os.cpu_count(), "threads": args.threads},
        "bev": {"C": C, "H": H, "W": W},
        "memcpy_GBps": round(mem_bw / 1e9, 3),
        "warp": rows,
        "target_ratio_at_B64": TARGETS,
        "ratio_at_B64": at64,
        "meets_target": {k: v >= TARGETS[k.split("/")[1]] for k, v in at64.items()},
        "raster_ms_per_step": round(t_raster * 1e3, 3),
        "reference_clip_ms": {"steps": T, "ms": round(t_cache * 1e3, 1),
                              "every_4th_step_ms": round(t_lazy * 1e3, 1),
                              "MB": round(prov.cache.nbytes / 1e6, 2)},
    }, indent=1))


if __name__ == "__main__":
    main()
