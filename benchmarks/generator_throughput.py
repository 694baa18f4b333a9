"""Throughput of the default generator and discriminator; prints one JSON object.

  scene_decisions_per_s       generator sampling (scene encoding + K DDIM steps, M
                              candidates) for B scenes, scenes per second
  decisions_with_scoring_per_s  the same plus discriminator scoring and argmax
  disc_score_ms               discriminator scoring of B × M candidates (ms)
  il_train_samples_per_s      IL loss forward + backward + AdamW step, scenes per second

Also: the model FLOPs of one decision batch (torch's FlopCounterMode, with CPU attention
counted: :func:`model_flops`), this CPU's matmul throughput (GFLOP/s of a 1024³ and of a
DiT-shaped 2048×128×256 float32 matmul at the same thread count), its float32 FMA peak
(``cpu_peak.py``), the ratio of achieved model FLOP/s to both, and what the issue's target
of 400 decisions/s with scoring would need, as a multiple of that peak
(``target_over_fma_peak``: above 1, no float32 implementation of this model reaches it on
this CPU); the load average.

``--sampler ddim truncated`` (any of ``ddim``, ``truncated``, with ``:K`` for the steps,
e.g. ``ddim:2``) times those samplers side by side instead: each repeat runs every variant
once in turn (so load on a shared CPU hits them alike), and reports per variant decisions/s
with scoring, sampling alone, GFLOP per decision and the speed-up over the first variant.
The generators share their weights (same seed); the truncated one gets random anchors
(timing does not depend on their values). A ``+shared`` suffix (``truncated:2+shared``)
scores with a shared-encoder D (``ModelConfig.disc_encoder``): the decision's scene is
encoded once, by G, and D reads those tokens, as ``GeneratorPlanner`` does; ``+own`` (the
default) is D with its own encoders.

``--linear onednn aten`` times every variant under each linear backend
(rad2cli.models.linear: oneDNN's matmul at inference, or torch's ``F.linear``), in the same
alternation; the variants are then named ``VARIANT@BACKEND``.

Medians over ``--repeats`` timed runs after one warm-up. For stable CPU timings run with
MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824 (glibc otherwise
returns big buffers to the OS between calls, and timings jump).

Threads on a shared machine: with 2 intra-op threads and the other core busy, OpenMP's
spin-waiting makes every op wait for a descheduled peer (measured 5x slower than one
thread under load). ``--wait-policy passive`` sets OMP_WAIT_POLICY=PASSIVE before torch
starts (it is read once, at import), which removes most of that penalty.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

if "--wait-policy" in sys.argv:  # must be in the environment before OpenMP starts (torch import)
    os.environ["OMP_WAIT_POLICY"] = sys.argv[sys.argv.index("--wait-policy") + 1].upper()

import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rad2cli.ablate.compute import random_observation  # noqa: E402
from rad2cli.models.discriminator import Discriminator  # noqa: E402
from rad2cli.models.encoders import ModelConfig  # noqa: E402
from rad2cli.models.generator import Generator  # noqa: E402
from rad2cli.models.linear import LINEAR_BACKENDS, active_backend, linear, linear_backend, onednn_op  # noqa: E402
from rad2cli.sim.types import BEVConfig, Observation, ObsConfig, PlanConfig  # noqa: E402

TARGET_DECISIONS_PER_S = 400
"""Issue 13's policy target: scene decisions/s with scoring at B = 64, M = 32, K = 10."""


def model_flops(fn) -> int:
    """FLOPs of fn() by torch's FlopCounterMode (linear layers on torch's own op, which it
    counts; oneDNN's does the same products), with the CPU flash-attention kernel
    counted like the CUDA ones (torch leaves it out: 14 % of a decision's FLOPs at the defaults)."""
    cpu_sdpa = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: sdpa_flop.__wrapped__}  # unwrapped: the mode wraps it
    with FlopCounterMode(display=False, custom_mapping=cpu_sdpa) as fc, linear_backend("aten"):  # it counts aten ops only
        fn()
    return fc.get_total_flops()


def random_obs(batch: int, obs: ObsConfig, bev: BEVConfig, device: str) -> Observation:
    """The ablation's timing observations (seed 0), on ``device``."""
    return random_observation(batch, obs, bev, seed=0).to(device)


def timed(fn, repeats: int, device: str) -> float:
    """Median seconds of fn() over repeats (after one warm-up)."""
    def sync():
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    fn()
    sync()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def parse_variant(text: str, cfg: ModelConfig) -> tuple[str, int, str]:
    """``ddim``, ``truncated``, ``NAME:K``, each optionally ``+own``/``+shared`` → (sampler,
    K, D's encoder); K defaults to the sampler's, the encoder to "own"."""
    spec, _, enc = text.partition("+")
    name, _, k = spec.partition(":")
    if name not in ("ddim", "truncated"):
        raise SystemExit(f"--sampler: unknown sampler {name!r} (ddim, truncated)")
    if enc not in ("", "own", "shared"):
        raise SystemExit(f"--sampler: unknown discriminator encoder {enc!r} (own, shared)")
    return name, int(k) if k else (cfg.trunc_sample_steps if name == "truncated" else cfg.sample_steps), enc or "own"


def decide_fn(gen, disc, obs, m: int, k: int, seed):
    """One decision batch with scoring: G samples, D scores, argmax. A shared D reads the
    scene tokens G encoded for the decision (one encoding), as GeneratorPlanner does."""
    if not disc.shared:
        return lambda: disc(obs, gen.sample(obs, m, k, generator=seed)).argmax(1)

    def decide():
        ctx = gen.scene_context(obs)
        cand = gen.sample(obs, m, k, generator=seed, context=ctx)
        return disc(obs, cand, tokens=(ctx.tokens, ctx.mask)).argmax(1)

    return decide


def compare_samplers(args, variants: list[str]) -> dict:
    """Decisions/s with scoring and FLOPs per decision of each sampler variant, timed in
    alternation (module docstring)."""
    base = ModelConfig()
    plan, obs_cfg, bev_cfg, dev = PlanConfig(), ObsConfig(), BEVConfig(), args.device
    m = args.candidates or base.num_candidates
    obs = random_obs(args.batch, obs_cfg, bev_cfg, dev)
    gens, discs, runs = {}, {}, {}
    seed = torch.Generator(device=dev).manual_seed(0)
    for text in variants:
        name, k, enc = parse_variant(text, base)
        if name not in gens:
            torch.manual_seed(0)  # the same weights for every sampler
            gens[name] = Generator(replace(base, sampler=name), plan, obs_cfg, bev_cfg).to(dev).eval()
            if name == "truncated":
                with torch.no_grad():
                    gens[name].anchors.normal_(generator=torch.Generator().manual_seed(1))
        if enc not in discs:
            torch.manual_seed(0)
            discs[enc] = Discriminator(replace(base, disc_pairwise=args.disc_pairwise, disc_encoder=enc), plan, obs_cfg,
                                       bev_cfg).to(dev).eval()
        gens[name].check_sampling_args(m, k)
        runs[text] = (gens[name], k, enc, decide_fn(gens[name], discs[enc], obs, m, k, seed))
    backends = args.linear or [active_backend()]
    if len(backends) > 1:
        runs = {f"{v}@{b}": (*run, b) for v, run in runs.items() for b in backends}
    else:
        runs = {v: (*run, backends[0]) for v, run in runs.items()}
    sync = torch.cuda.synchronize if dev.startswith("cuda") else (lambda: None)
    times = {v: {"decide": [], "sample": []} for v in runs}
    with torch.inference_mode():
        for rep in range(args.repeats + 1):  # repeat 0 warms up
            for v, (g, k, _, decide, backend) in runs.items():
                for what, fn in (("decide", decide), ("sample", lambda: g.sample(obs, m, k, generator=seed))):
                    with linear_backend(backend):
                        t0 = time.perf_counter()
                        fn()
                        sync()
                        if rep:
                            times[v][what].append(time.perf_counter() - t0)
        out = {}
        for v, (g, k, enc, decide, backend) in runs.items():
            flops = model_flops(decide)
            t_dec, t_gen = statistics.median(times[v]["decide"]), statistics.median(times[v]["sample"])
            out[v] = {"sampler": g.cfg.sampler, "steps": k, "disc_encoder": enc, "linear": backend,
                      "decisions_with_scoring_per_s": round(args.batch / t_dec, 1),
                      "scene_decisions_per_s": round(args.batch / t_gen, 1),
                      "gflop_per_decision": round(flops / args.batch / 1e9, 4),
                      "achieved_gflop_per_s_with_scoring": round(flops / t_dec / 1e9, 1)}
    first = next(iter(out.values()))
    for v in out.values():
        v["speedup_over_first"] = round(v["decisions_with_scoring_per_s"] / first["decisions_with_scoring_per_s"], 2)
        v["flop_ratio_first_over_this"] = round(first["gflop_per_decision"] / v["gflop_per_decision"], 2)
    return {"device": dev, "threads": torch.get_num_threads(), "batch": args.batch, "num_candidates": m,
            "num_anchors": base.num_anchors, "trunc_step": base.trunc_step, "disc_pairwise": args.disc_pairwise,
            "repeats": args.repeats, "timing": "alternating, one run of each variant per repeat; medians",
            "load_average_1min": round(os.getloadavg()[0], 2), "variants": out, "torch": torch.__version__}


def print_comparison(args) -> None:
    """:func:`compare_samplers` with this CPU's FMA peak, as JSON."""
    res = compare_samplers(args, args.sampler)
    if args.device == "cpu":
        from cpu_peak import fma_peak_gflop_per_s  # after the timings: numba's threads stay idle until here

        res["fma_peak_gflop_per_s"] = round(fma_peak_gflop_per_s(args.threads), 1)
        for v in res["variants"].values():
            v["achieved_over_fma_peak"] = round(v["achieved_gflop_per_s_with_scoring"] / res["fma_peak_gflop_per_s"], 3)
    print(json.dumps(res, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--candidates", type=int, default=None, help="M (default: ModelConfig.num_candidates)")
    ap.add_argument("--steps", type=int, default=None, help="K (default: ModelConfig.sample_steps)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--disc-pairwise", action=argparse.BooleanOptionalAction, default=True,
                    help="D with candidate-agent clearance features, as rad2 rl builds it (default; --no-disc-pairwise: the paper's D)")
    ap.add_argument("--wait-policy", choices=["active", "passive"], default=None,
                    help="OMP_WAIT_POLICY for this process (default: the environment's)")
    ap.add_argument("--sampler", nargs="+", default=None, metavar="NAME[:K][+ENC]",
                    help="compare samplers side by side (ddim, truncated; +own/+shared: D's encoder; "
                         "e.g. ddim truncated truncated:2+shared truncated:1+shared)")
    ap.add_argument("--linear", nargs="+", choices=LINEAR_BACKENDS, default=None,
                    help="with --sampler: time each variant under these linear backends (default: the active one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.sampler:
        return print_comparison(args)

    cfg, plan, obs_cfg, bev_cfg = ModelConfig(), PlanConfig(), ObsConfig(), BEVConfig()
    m = args.candidates or cfg.num_candidates
    k = args.steps or cfg.sample_steps
    dev = args.device
    gen = Generator(cfg, plan, obs_cfg, bev_cfg).to(dev).eval()
    disc = Discriminator(replace(cfg, disc_pairwise=args.disc_pairwise), plan, obs_cfg, bev_cfg).to(dev).eval()
    obs = random_obs(args.batch, obs_cfg, bev_cfg, dev)
    seed = torch.Generator(device=dev).manual_seed(0)

    with torch.inference_mode():
        t_gen = timed(lambda: gen.sample(obs, m, k, generator=seed), args.repeats, dev)
        traj = gen.sample(obs, m, k, generator=seed)
        t_disc = timed(lambda: disc(obs, traj), args.repeats, dev)
        t_dec = timed(lambda: disc(obs, gen.sample(obs, m, k, generator=seed)).argmax(1), args.repeats, dev)

        gen_flops = model_flops(lambda: gen.sample(obs, m, k, generator=seed))
        disc_flops = model_flops(lambda: disc(obs, traj))
        mm = {}
        for name, (a, b, c) in (("1024x1024x1024", (1024, 1024, 1024)), ("2048x128x256", (2048, 128, 256))):
            x, w = torch.randn(a, b, device=dev), torch.randn(b, c, device=dev)
            mm[name] = round(2 * a * b * c / timed(lambda: x @ w, max(args.repeats, 20), dev) / 1e9, 1)
            if dev == "cpu" and onednn_op() is not None:  # the product rad2cli.models.linear runs on
                wt = w.t().contiguous()
                with linear_backend("onednn"):
                    mm[name + "_onednn"] = round(2 * a * b * c / timed(lambda: linear(x, wt), max(args.repeats, 20), dev)
                                                 / 1e9, 1)

    gen.train()
    opt = torch.optim.AdamW(gen.parameters(), lr=1e-4)
    target = torch.cumsum(torch.rand(args.batch, plan.num_waypoints, 2, device=dev), 1)

    def train_step():
        loss, _ = gen.loss(obs, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    t_train = timed(train_step, args.repeats, dev)
    from cpu_peak import fma_peak_gflop_per_s  # after the timings: numba's threads stay idle until here

    peak = fma_peak_gflop_per_s(args.threads) if dev == "cpu" else None
    achieved = (gen_flops + disc_flops) / t_dec / 1e9
    needed = (gen_flops + disc_flops) / args.batch * TARGET_DECISIONS_PER_S / 1e9

    print(json.dumps({
        "device": dev,
        "threads": torch.get_num_threads(),
        "malloc_env_set": "MALLOC_MMAP_THRESHOLD_" in os.environ,
        "batch": args.batch,
        "num_candidates": m,
        "disc_pairwise": args.disc_pairwise,
        "sample_steps": k,
        "generator_params": sum(p.numel() for p in gen.parameters()),
        "discriminator_params": sum(p.numel() for p in disc.parameters()),
        "scene_decisions_per_s": round(args.batch / t_gen, 1),
        "generator_sample_ms": round(t_gen * 1e3, 1),
        "disc_score_ms": round(t_disc * 1e3, 1),
        "decisions_with_scoring_per_s": round(args.batch / t_dec, 1),
        "il_train_samples_per_s": round(args.batch / t_train, 1),
        "il_draws_per_scene": cfg.il_draws_per_scene,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "generator_gflop_per_batch": round(gen_flops / 1e9, 2),
        "discriminator_gflop_per_batch": round(disc_flops / 1e9, 2),
        "matmul_gflop_per_s": mm,
        "achieved_gflop_per_s_with_scoring": round(achieved, 1),
        "achieved_over_matmul_1024": round(achieved / mm["1024x1024x1024"], 3),
        "fma_peak_gflop_per_s": None if peak is None else round(peak, 1),
        "achieved_over_fma_peak": None if peak is None else round(achieved / peak, 3),
        "target_decisions_per_s": TARGET_DECISIONS_PER_S,
        "target_gflop_per_s": round(needed, 1),
        "target_over_fma_peak": None if peak is None else round(needed / peak, 2),
        "decisions_per_s_at_fma_peak": None if peak is None else round(peak * 1e9 / ((gen_flops + disc_flops) / args.batch), 1),
        "torch": torch.__version__,
    }, indent=1))


if __name__ == "__main__":
    main()
