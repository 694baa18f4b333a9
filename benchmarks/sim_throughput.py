"""BEV-Warp environment throughput (planner excluded). Prints JSON.

Env-steps per second at B = 1, 16, 64, 256 for each H_reuse: the observation (reference
BEV warp + vector inputs) at each decision, the iLQR tracker, dynamics, collision, TTC,
off-road and progress. The trajectories fed in are the logged futures (computing them is
excluded from the timing, like a planner). Reference rasters are filled before timing
(they are computed once per clip and cached) and the tracker is called once first (the
compiled kernel's load, when numba is installed). Each configuration is timed ``--runs``
times: the median and the spread (min, max) are reported, since the machine is shared;
``env_steps_per_cpu_s`` (median) counts this process's CPU time (all threads) instead of
wall time, which does not change with how busy the machine is.
Also: the warp's time and bandwidth as a fraction of this machine's memcpy bandwidth
(``np.copyto`` of 256 MiB, median of 5, as ``warp_bandwidth.py`` measures it).

``--warm-start`` wires the iLQR warm start (``ilqr.track(..., warm_start=
ilqr.shift_controls(env.controls[idx], env.k[idx]))``) into ``BEVWarpEnv.commit`` for
the run, to measure what passing it from the environment gains.

    MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824 \\
    python benchmarks/sim_throughput.py [--h-reuse 1 4 8] [--steps 40] [--runs 5] [--warm-start]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time

import numpy as np

from rad2cli.data.sources.synthetic import generate
from rad2cli.sim import ilqr
from rad2cli.sim.env import BEVWarpEnv, EnvConfig
from rad2cli.sim.planners import extrapolate_invalid
from rad2cli.sim.scene import pack_scenes
from rad2cli.sim.warp import relative_transform, warp


@contextlib.contextmanager
def warm_started_commits():
    """Benchmark-only: BEVWarpEnv.commit passes the previous solution, shifted by the steps
    executed since, as the tracker's warm start (what env.py is meant to do)."""
    commit, track = BEVWarpEnv.commit, ilqr.track

    def patched(self, idx, traj_ego):
        idx = np.asarray(idx, np.int64)
        warm = ilqr.shift_controls(self.controls[idx], self.k[idx])
        ilqr.track = lambda *a, **kw: track(*a, warm_start=warm, **kw)
        try:
            commit(self, idx, traj_ego)
        finally:
            ilqr.track = track

    BEVWarpEnv.commit = patched
    try:
        yield
    finally:
        BEVWarpEnv.commit = commit


def _run_once(scene, provider, idx, cfg, steps: int) -> tuple[float, float]:
    """(env-steps per wall-clock second, env-steps per CPU second of this process, all
    threads): the CPU rate does not depend on how the OS shares a busy machine."""
    env = BEVWarpEnv(scene, idx, cfg, provider=provider)
    t_plan = c_plan = 0.0
    done_steps = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        p = env.plan_indices()
        if len(p):
            env.observe(p)
            tp, cp = time.perf_counter(), time.process_time()
            traj, mask = env.logged_future(p)
            traj = extrapolate_invalid(traj, mask)
            t_plan += time.perf_counter() - tp
            c_plan += time.process_time() - cp
            env.commit(p, traj)
        done_steps += int((~env.done).sum())
        env.advance()
        if env.done.all():
            break
    wall = time.perf_counter() - t0 - t_plan
    cpu = time.process_time() - c0 - c_plan
    return done_steps / wall, done_steps / cpu


def env_steps_per_s(scene, provider, B: int, h_reuse: int, steps: int, runs: int = 5, agents: str = "log") -> dict:
    cfg = EnvConfig(h_reuse=h_reuse, agents=agents)
    idx = np.arange(B) % scene.num_clips
    rates, cpu_rates = zip(*[_run_once(scene, provider, idx, cfg, steps) for _ in range(runs)])
    return {"B": B, "h_reuse": h_reuse, "agents": agents, "env_steps_per_s": round(float(np.median(rates)), 1),
            "min": round(min(rates), 1), "max": round(max(rates), 1),
            "env_steps_per_cpu_s": round(float(np.median(cpu_rates)), 1), "runs": runs}


def memcpy_bandwidth(nbytes: int = 256 << 20, repeats: int = 5) -> float:
    """Bytes moved per second (read + write) by np.copyto of an ``nbytes`` buffer (median)."""
    a = np.ones(nbytes, np.uint8)
    b = np.empty_like(a)
    np.copyto(b, a)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        np.copyto(b, a)
        ts.append(time.perf_counter() - t)
    return 2 * nbytes / float(np.median(ts))


def warp_bandwidth(B: int = 64, dtype=np.uint8, layout: str | None = None, repeats: int = 20) -> dict:
    """Median time of ``warp`` on random features (B, 8, 128, 128) in ``layout``: "planar"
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
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        warp(ref, M)
        ts.append(time.perf_counter() - t)
    t = float(np.median(ts))
    return {"B": B, "layout": layout, "dtype": np.dtype(dtype).name, "ms": round(t * 1e3, 2),
            "ms_min": round(min(ts) * 1e3, 2), "bytes_per_s": 2 * ref.nbytes / t}


def tracker_backend() -> str:
    """Which iLQR path EnvConfig's tracker runs ("numba" or "numpy")."""
    kernel = getattr(ilqr, "_kernel", None)  # absent before the compiled path existed
    return "numba" if kernel is not None and kernel(EnvConfig().tracker.backend) is not None else "numpy"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h-reuse", type=int, nargs="*", default=[1, 4, 8])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 16, 64, 256])
    ap.add_argument("--clips", type=int, default=16)
    ap.add_argument("--warm-start", action="store_true", help="wire the iLQR warm start into commit (see docstring)")
    ap.add_argument("--no-warp", action="store_true", help="skip the warp bandwidth rows")
    ap.add_argument("--agents", nargs="*", default=["log"], help="log and/or idm (reactive agents' cost)")
    a = ap.parse_args()
    clips = list(generate(a.clips, seed=1))
    scene = pack_scenes(clips)
    # fill the per-clip reference cache (once per clip, as in real use) and load the tracker
    warm = BEVWarpEnv(scene, np.arange(scene.num_clips), EnvConfig())
    for s in range(scene.num_clips):
        warm.provider.cache.clip(scene, s)
    _run_once(scene, warm.provider, np.arange(scene.num_clips), EnvConfig(), 2)
    rows = []
    with warm_started_commits() if a.warm_start else contextlib.nullcontext():
        for agents in a.agents:
            for h in a.h_reuse:
                for B in a.batches:
                    rows.append(env_steps_per_s(scene, warm.provider, B, h, a.steps, a.runs, agents))
    out = {"benchmark": "sim_throughput", "ilqr_backend": tracker_backend(), "warm_start": a.warm_start,
           "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(), "env_steps": rows}
    if not a.no_warp:
        mem = memcpy_bandwidth()
        warps = [warp_bandwidth(64, np.uint8), warp_bandwidth(64, np.float32, "planar"),
                 warp_bandwidth(64, np.float32, "chw")]
        for w in warps:
            w["fraction_of_memcpy"] = round(w.pop("bytes_per_s") / mem, 3)
        out.update(memcpy_bytes_per_s=round(mem), warp=warps)
    out["targets"] = {"env_steps_per_s_at_B64": {"h_reuse=4": 5000, "h_reuse=1": 2000},
                      "warp_fraction_of_memcpy_at_B64": {"uint8": 0.25, "float32": 0.60}}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
