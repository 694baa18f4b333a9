"""RL collection and update speed, split per phase (``rad2 rl``'s own timers).

Runs ``--batches`` batches of ``rad2 rl`` (B = C × G environments, M candidates, K DDIM
steps, H_reuse 8, no evaluation or baselines) and prints JSON: env-steps/s of rollout
collection with the policy in the loop, and seconds per phase (collection, the
discriminator update over the buffer, the generator update on turnover batches), as
medians over batches with min–max, plus the load average. D starts from the generator's
head (``disc_init="head"``: no supervised scorer to train first).

    RAD2_HOME=... python benchmarks/rl_throughput.py --dataset demo-curated --generator PRETRAIN_RUN \
        [--setups local ray:1 ray:2] [--clips-per-task 8]

``-K`` defaults to the generator's own sampler's steps (10 DDIM, 2 truncated);
``--disc-encoder shared`` has D read G's scene tokens (one encoding per decision);
``--linear aten`` runs torch's own linear op instead of oneDNN's (rad2cli.models.linear).
``collect_env_steps_per_s_scaled_to_slow_machine`` is issue 31's target figure: collection
× 78 / this CPU's ``cpu_peak.py`` GFLOP/s, by today's peak and by the 64-lane one.

Set OMP_NUM_THREADS=1 so that ``local`` uses one core like one Ray worker. ``--device
cuda`` runs the networks on a GPU (``rad2 rl --device``); ``policy_bound`` then times the
policy there and leaves out the CPU's matmul and FMA figures.

``policy_bound`` (per setup, from its last checkpoints): what the policy alone costs and
the most this CPU could give. The generator's sampling plus the discriminator's scoring of
one decision batch (B = 64 random observations, M, K) is counted in FLOPs (torch's
FlopCounterMode, CPU attention included: ``generator_throughput.model_flops``) and timed;
a batch's policy time is estimated as decisions / 64 × that time (its share of the
collection time), and its floor as decisions × FLOPs per decision over this CPU's float32
matmul throughput (a 1024³ matmul at the same thread count, on the active linear backend). The collection can never
beat ``env_steps_per_s_ceiling`` = env-steps per batch / that floor (the simulator counted
as free), nor ``env_steps_per_s_at_fma_peak``, the same with every FLOP at the CPU's
float32 FMA peak (``cpu_peak.py``), a physical limit.

``--setups``: one run per setup, ``local`` or ``ray:N`` (N Ray workers on a local
instance), same seed and tasks; the first ``--warmup`` batches are left out of the medians
(a Ray worker reads and packs the train scene and builds the planner on its first task).
Prints each setup's numbers, the speed-up of each against the first, and the Ray
overhead per task: (collection time on Ray with one worker − local) / tasks.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np


SLOW_MACHINE_PEAK_GFLOP_S = 78.0
"""``cpu_peak.py`` on the slow machines of this kind (issue 31), with the 64-accumulator
loop of the time: collection is scaled to them as collection × 78 / this machine's peak,
by the current peak and by the 64-lane figure (``cpu_peak.py`` explains the difference)."""


def main() -> None:
    from rad2cli.models.linear import LINEAR_BACKENDS, active_backend, linear_backend

    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--generator", required=True)
    ap.add_argument("--batches", type=int, default=9)
    ap.add_argument("--clips-per-batch", type=int, default=16)
    ap.add_argument("--group-size", type=int, default=4)
    ap.add_argument("-M", type=int, default=32)
    ap.add_argument("-K", type=int, default=None, help="denoising steps (default: the generator's sampler's)")
    ap.add_argument("--disc-encoder", choices=["own", "shared"], default="own",
                    help="D's scene encoder (RLConfig.disc_encoder): shared reads G's scene tokens")
    ap.add_argument("--linear", choices=LINEAR_BACKENDS, default=None,
                    help="linear backend (rad2cli.models.linear; default: the active one)")
    ap.add_argument("--clips-per-task", type=int, default=8)
    ap.add_argument("--setups", nargs="+", default=["local"])
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--device", default="cpu", help="where the networks run: cpu or cuda[:N]")
    a = ap.parse_args()

    with linear_backend(a.linear or active_backend()):
        results = [run_setup(a, s) for s in a.setups]
    out = {"setups": results}
    base = results[0]["collect_env_steps_per_s"]["median"]
    out["speedup_vs_first"] = {r["setup"]: round(r["collect_env_steps_per_s"]["median"] / base, 3) for r in results}
    by = {r["setup"]: r for r in results}
    if "local" in by and "ray:1" in by:
        tasks = -(-a.clips_per_batch // a.clips_per_task)
        out["ray_overhead_per_task_s"] = round((by["ray:1"]["collect_s"]["median"] - by["local"]["collect_s"]["median"])
                                               / tasks, 3)
    print(json.dumps(out, indent=1))


def run_setup(a, setup: str) -> dict:
    """One rl run on ``setup`` ("local" or "ray:N"); medians of its batches after the warm-up."""
    from rad2cli.backends import Execution
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.tracking.runs import find_run, read_metrics

    backend, _, workers = setup.partition(":")
    cfg = RLConfig(batches=a.batches, clips_per_batch=a.clips_per_batch, group_size=a.group_size, candidates=a.M,
                   sample_steps=a.K, disc_encoder=a.disc_encoder, eval_every=10**6, baselines=False, val_clips=2, eval_clips=2, disc_init="head",
                   execution=Execution(backend, None, int(workers) if workers else None, a.device),
                   clips_per_task=a.clips_per_task)
    run_id, _, _ = train_rl(a.dataset, a.generator, cfg, seed=0)
    m = read_metrics(find_run(run_id)["path"])
    m = m[(m.step > a.warmup) & (m.step <= a.batches)]

    def stat(name):
        v = m[m.name == name].value.to_numpy()
        return None if not len(v) else {"median": round(float(np.median(v)), 3), "min": round(float(v.min()), 3),
                                         "max": round(float(v.max()), 3), "n": int(len(v))}

    by_step = lambda name: m[m.name == name].set_index("step").value  # noqa: E731
    collect = by_step("time/collect_s")
    bound = policy_bound(find_run(run_id)["path"], a.M, a.K, stat("rollout/decisions")["median"],
                         float((collect * by_step("rollout/env_steps_per_s")).median()), float(collect.median()),
                         device=a.device)
    collect_rate = stat("rollout/env_steps_per_s")
    scaled = {}
    if "fma_peak_gflop_per_s" in bound:  # the target: collection × 78 / this CPU's peak
        for key in ("fma_peak_gflop_per_s", "fma_peak_64_lanes_gflop_per_s"):
            scaled[key] = round(collect_rate["median"] * SLOW_MACHINE_PEAK_GFLOP_S / bound[key], 1)
    from rad2cli.models.linear import active_backend

    return {"setup": setup, "run": run_id, "device": a.device, "B": a.clips_per_batch * a.group_size, "M": a.M,
            "K": bound["K"], "disc_encoder": a.disc_encoder, "linear": active_backend(), "h_reuse": cfg.h_reuse,
            "collect_env_steps_per_s_scaled_to_slow_machine": scaled, "clips_per_task": a.clips_per_task,
            "collect_env_steps_per_s": collect_rate, "collect_s": stat("time/collect_s"),
            "disc_update_s": stat("time/disc_update_s"), "gen_update_s": stat("time/gen_update_s"),
            "decisions_per_batch": stat("rollout/decisions"), "policy_bound": bound,
            "load_average": os.getloadavg()}


def policy_bound(run_path, M: int, K: int, decisions: float, env_steps: float, collect_s: float, batch: int = 64,
                 repeats: int = 5, device: str = "cpu") -> dict:
    """The policy's cost per collection batch and this CPU's floor for it (module docstring).
    decisions, env_steps, collect_s: medians per batch of the run at ``run_path``."""
    import sys
    from pathlib import Path

    import torch

    from rad2cli.models.checkpoint import load_model

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from cpu_peak import LANES, fma_by_lanes
    from generator_throughput import decide_fn, model_flops, random_obs, timed

    ck = Path(run_path) / "checkpoints"
    gen = load_model(ck / "generator_last.safetensors", device).eval()
    disc = load_model(ck / "discriminator_last.safetensors", device).eval()
    K = gen.check_sampling_args(M, K)  # None: the sampler's own steps
    obs = random_obs(batch, gen.obs_cfg, gen.bev_cfg, "cpu")  # on the CPU, as the simulator hands them over
    decide = decide_fn(gen, disc, obs, M, K, torch.Generator().manual_seed(0))

    with torch.inference_mode():
        flop_per_decision = model_flops(decide) / batch
        t_batch = timed(decide, repeats, device)
    policy_s = decisions / batch * t_batch
    out = {"K": K, "sampler": gen.cfg.sampler, "threads": torch.get_num_threads(), "gflop_per_decision": round(flop_per_decision / 1e9, 4),
           "decision_batch_s": round(t_batch, 4), "policy_s_per_batch": round(policy_s, 2),
           "policy_share_of_collect": round(policy_s / collect_s, 3), "env_steps_per_batch": round(env_steps)}
    if device != "cpu":  # the CPU's arithmetic limits say nothing about a GPU's
        return out
    with torch.inference_mode():
        from rad2cli.models.linear import linear

        x, w = torch.randn(1024, 1024), torch.randn(1024, 1024)
        matmul = 2 * 1024**3 / timed(lambda: linear(x, w), 20, "cpu")  # on the active linear backend
    by_lanes = fma_by_lanes(torch.get_num_threads())
    peak, peak_64 = max(by_lanes.values()) * 1e9, by_lanes[LANES[0]]
    floor_s = decisions * flop_per_decision / matmul
    return {**out, "matmul_gflop_per_s": round(matmul / 1e9, 1),
            "achieved_over_matmul": round(flop_per_decision * batch / t_batch / matmul, 3),
            "policy_floor_s_per_batch": round(floor_s, 2), "env_steps_per_s_ceiling": round(env_steps / floor_s, 1),
            "fma_peak_gflop_per_s": round(peak / 1e9, 1), "fma_peak_64_lanes_gflop_per_s": round(peak_64, 1),
            "achieved_over_fma_peak": round(flop_per_decision * batch / t_batch / peak, 3),
            "env_steps_per_s_at_fma_peak": round(env_steps / (decisions * flop_per_decision / peak), 1)}

if __name__ == "__main__":
    main()
