"""Time the Rerun logging of rollouts and clips; prints JSON.

Default workload (the run default records 8 clips' rollouts): 150-step rollouts with
M=32 candidates of 8 waypoints, 12 agents, 8x128x128 uint8 BEVs (reference + warped),
a decision at every step (worst case; latched execution decides less often), and a
150-step dataset clip with 20 tracks. Times are wall clock including the final flush
and footer (Rerun encodes on background threads, so ``close`` is part of the cost).

    .venv/bin/python benchmarks/recording_overhead.py [--rollouts 8] [--steps 150] [--m 32]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from rad2cli.data.clip import Clip, MapElement


def synthetic_clip(clip_id: str, steps: int, tracks: int, rng) -> Clip:
    t = np.arange(steps) * 0.1
    lanes = rng.integers(0, 3, tracks) * 3.5
    speed = rng.uniform(0, 15, tracks)
    speed[0] = 10.0
    start = rng.uniform(-30, 80, tracks)
    start[0] = 0.0
    x = start[:, None] + speed[:, None] * t
    y = np.broadcast_to(lanes[:, None], x.shape).copy()
    y[0] = 0.0
    kinds = np.array(["vehicle"] * tracks, dtype=object)
    kinds[1::5] = "pedestrian"
    kinds[2::7] = "cyclist"
    kinds[0] = "vehicle"
    valid = rng.uniform(size=x.shape) > 0.05
    valid[0] = True
    xs = np.linspace(-50, 250, 121)
    elems = [MapElement(f"l{k}", "lane_center", xs, np.full_like(xs, 3.5 * k)) for k in range(3)]
    elems += [MapElement(f"b{k}", "lane_boundary", xs, np.full_like(xs, 3.5 * k - 1.75)) for k in range(4)]
    elems += [
        MapElement("route", "route", xs[10:], np.zeros_like(xs[10:])),
        MapElement("road", "drivable_area", np.array([-50, 250, 250, -50.0]), np.array([-1.75, -1.75, 8.75, 8.75])),
    ]
    return Clip(
        clip_id=clip_id, source="bench", scenario="unknown", dt=0.1, ego_track_id="t0",
        track_ids=np.array([f"t{i}" for i in range(tracks)], dtype=object), kinds=kinds,
        x=x, y=y, yaw=np.zeros_like(x), vx=np.broadcast_to(speed[:, None], x.shape).copy(), vy=np.zeros_like(x),
        length=np.full_like(x, 4.5), width=np.full_like(x, 2.0), valid=valid, map=tuple(elems),
    )


def synthetic_trace(clip: Clip, rollout: int, m: int, tp: int, bev_hw: int, decision_every: int, rng):
    from rad2cli.sim.trace import RolloutTrace
    from rad2cli.sim.types import BEVConfig

    steps = clip.num_steps
    cfg = BEVConfig(height_px=bev_hw, width_px=bev_hw, ego_row_px=0.75 * bev_hw, ego_col_px=bev_hw / 2)
    ego = np.stack([clip.x[0] * 0.95, 0.2 * np.sin(np.arange(steps) * 0.05), np.zeros(steps)], axis=1)
    candidates = np.full((steps, m, tp, 2), np.nan)
    scores = np.full((steps, m), np.nan)
    chosen = np.full(steps, -1)
    dec = np.arange(0, steps, decision_every)
    h = np.arange(1, tp + 1) * 0.5
    spread = np.linspace(2.0, 14.0, m)
    lat = np.linspace(-0.6, 0.6, m)
    candidates[dec, :, :, 0] = ego[dec, None, None, 0] + spread[None, :, None] * h
    candidates[dec, :, :, 1] = ego[dec, None, None, 1] + lat[None, :, None] * h
    scores[dec] = rng.uniform(size=(dec.size, m))
    chosen[dec] = scores[dec].argmax(axis=1)
    bev = np.zeros((steps, 8, bev_hw, bev_hw), dtype=np.uint8)
    bev[:, 0, :, bev_hw // 4: 3 * bev_hw // 4] = 255
    bev[:, 1, :, bev_hw // 2] = 255
    bev[:, 3, :, bev_hw // 2 - 1: bev_hw // 2 + 1] = 255
    for k in range(6):
        r = (np.arange(steps) + 13 * k) % bev_hw
        for t in range(steps):
            bev[t, 4, r[t]: r[t] + 9, 20 + 15 * k: 24 + 15 * k] = 255
    bev[:, 6:] = 128
    return RolloutTrace(
        clip_id=clip.clip_id, scenario="unknown", dt=clip.dt, rollout=rollout, ego_pose=ego,
        ego_log=np.stack([clip.x[0], clip.y[0], clip.yaw[0]], axis=1), ego_size=np.array([4.5, 2.0]),
        agent_pose=np.stack([clip.x[1:], clip.y[1:], clip.yaw[1:]], axis=-1), agent_size=np.tile([4.5, 2.0], (clip.num_tracks - 1, 1)),
        agent_valid=clip.valid[1:], agent_kind=clip.kinds[1:], map=clip.map, candidates=candidates, scores=scores,
        chosen=chosen, ttc=np.linspace(10, 2, steps), progress=ego[:, 0] - ego[0, 0], bev_ref=bev,
        bev_warped=np.roll(bev, 2, axis=-1), bev_config=cfg, events=[(steps // 2, "collision with t3"), (steps - 1, "end")],
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rollouts", type=int, default=8)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--m", type=int, default=32)
    ap.add_argument("--tp", type=int, default=8)
    ap.add_argument("--bev", type=int, default=128)
    ap.add_argument("--agents", type=int, default=12)
    ap.add_argument("--decision-every", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from rad2cli.viz.recording import Recorder, rerun_version
    from rad2cli.viz.scene import bev_composite, log_clip, log_rollout

    rng = np.random.default_rng(0)
    clips = [synthetic_clip(f"clip{i}", args.steps, args.agents + 1, rng) for i in range(args.rollouts)]
    traces = [synthetic_trace(c, 0, args.m, args.tp, args.bev, args.decision_every, rng) for c in clips]
    dataset_clip = synthetic_clip("ds", args.steps, 20, rng)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # warm-up: rerun's first use compiles/loads the arrow bindings
        with Recorder(tmp / "warm.rrd", "warm", "sim") as rec:
            log_rollout(rec, synthetic_trace(clips[0], 0, 4, 4, 16, 5, rng))

        one, run, clip_t, composite = [], [], [], []
        for r in range(args.repeats):
            t0 = time.perf_counter()
            with Recorder(tmp / f"one{r}.rrd", f"one{r}", "sim") as rec:
                log_rollout(rec, traces[0])
            one.append(time.perf_counter() - t0)

            t0 = time.perf_counter()
            with Recorder(tmp / f"run{r}.rrd", f"run{r}", "sim") as rec:
                for tr in traces:
                    log_rollout(rec, tr)
            run.append(time.perf_counter() - t0)

            t0 = time.perf_counter()
            with Recorder(tmp / f"ds{r}.rrd", f"ds{r}", "dataset") as rec:
                log_clip(rec, dataset_clip)
            clip_t.append(time.perf_counter() - t0)

            t0 = time.perf_counter()
            bev_composite(traces[0].bev_ref, traces[0].bev_config.channels)
            composite.append(time.perf_counter() - t0)

        sizes = {
            "rollout_rrd_bytes": (tmp / "one0.rrd").stat().st_size,
            "run_rrd_bytes": (tmp / "run0.rrd").stat().st_size,
            "clip_rrd_bytes": (tmp / "ds0.rrd").stat().st_size,
        }

    best = min
    out = {
        "rerun_version": rerun_version(),
        "config": vars(args),
        "rollout_s": best(one),
        "rollout_per_step_ms": 1e3 * best(one) / args.steps,
        f"run_{args.rollouts}_rollouts_s": best(run),
        "run_per_rollout_s": best(run) / args.rollouts,
        "clip_s": best(clip_t),
        "clip_per_step_ms": 1e3 * best(clip_t) / args.steps,
        "bev_composite_per_rollout_s": best(composite),
        **sizes,
        "note": "best of repeats; wall clock incl. flush + footer; compare run_*_s to the run's simulator time",
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
