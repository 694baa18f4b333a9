"""How far can reranking the generator's candidates go? Bounds for a discriminator.

Rolls the pretrained generator out (M candidates per decision, argmax of a selector) on a
random sample of *train* clips of a curated dataset (never its eval subsets) with:

- ``IL (random candidate)``: a uniform draw, the imitation baseline;
- ``rule, logged futures``: the rule score of ``rad2cli.rl.scorer.rule_scores`` (the anchor's
  and the supervised scorer's label) computed against the agents' logged futures, which with
  log-replayed agents is what will happen: a privileged selector, an upper bound for a D
  trained on those labels;
- ``rule, constant velocity``: the same rule with every agent extrapolated at its current
  velocity, the forecast D's clearance features (``--disc-pairwise``) encode;
- with ``--discriminator CKPT`` (repeatable), argmax of that D (e.g. an rl run's
  ``checkpoints/discriminator_last.safetensors`` or ``scorer.safetensors``).

Prints JSON: per selector, CR / AF-CR / Safety@1 on the safety clips and EP-Mean / EP@1.0
on the efficiency clips.

    RAD2_HOME=... python benchmarks/selection_bounds.py --dataset bench-curated \
        --generator PRETRAIN_RUN [--clips 96] [--seed 7] [--discriminator CKPT ...]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


class _VelocityScene:
    """A SceneBatch whose agents, from each decision's step on, move at their velocity then."""

    def __init__(self, scene, s: np.ndarray, t: np.ndarray):
        self._scene = scene
        ap, av = scene.agent_pose.copy(), scene.agent_valid.copy()
        T = ap.shape[2]
        for si, ti in zip(s, t):  # one decision per clip and call: the rows do not collide
            tp = max(ti - 1, 0)
            ok = av[si, :, ti] & av[si, :, tp]
            v = np.where(ok[:, None], (ap[si, :, ti, :2] - ap[si, :, tp, :2]) / max(ti - tp, 1), 0.0)
            k = np.arange(T - ti)
            ap[si, :, ti:, :2] = ap[si, :, ti, None, :2] + k[None, :, None] * v[:, None]
            ap[si, :, ti:, 2] = ap[si, :, ti, None, 2]
            av[si, :, ti:] = av[si, :, ti, None]
        self.agent_pose, self.agent_valid = ap, av

    def __getattr__(self, name):
        return getattr(self._scene, name)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--generator", required=True, help="a pretrain run")
    ap.add_argument("--clips", type=int, default=96, help="train clips per objective")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--discriminator", action="append", default=[], help="a discriminator checkpoint to rank by")
    a = ap.parse_args()

    import pandas as pd

    from rad2cli.engine.checkpoints import run_checkpoint
    from rad2cli.models.checkpoint import load_discriminator, load_generator
    from rad2cli.models.planner import GeneratorPlanner
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.scorer import rule_scores
    from rad2cli.rl.data import load_rl_data
    from rad2cli.rl.tables import policy_table
    from rad2cli.sim.bev import RasterProvider
    from rad2cli.sim.env import EnvConfig
    from rad2cli.sim.results import metrics_table
    from rad2cli.sim.scene import pack_scenes
    from rad2cli.tracking.runs import find_run

    torch.set_num_threads(1)
    cfg = RLConfig()
    _, data = load_rl_data(a.dataset, cfg, 0)
    gen = load_generator(run_checkpoint(find_run(a.generator))).eval()
    rng = np.random.default_rng(a.seed)
    ids, objective = [], {}
    for o in ("safety", "efficiency"):
        pick = sorted(rng.choice(data[f"{o}/train"], min(a.clips, len(data[f"{o}/train"])), replace=False))
        ids += pick
        objective.update({c: o for c in pick})
    scene = pack_scenes([data["clips"][i] for i in ids])
    provider = RasterProvider(gen.bev_cfg, cache_bytes=512 << 20)
    env_cfg = EnvConfig(h_reuse=cfg.h_reuse, agents=cfg.agents, plan=gen.plan_cfg, obs=gen.obs_cfg, bev=gen.bev_cfg)

    class RuleRanked(GeneratorPlanner):
        def __init__(self, name, velocity):
            super().__init__(gen, cfg.candidates, cfg.sample_steps, seed=0, name=name)
            self.velocity = velocity

        @torch.inference_mode()
        def plan(self, obs, env, idx, rngs=None):
            cand = self.gen.sample(obs, self.M, self.K, generator=self.g, noise=self.noise(rngs, len(idx)))
            cand = cand.numpy().astype(np.float64)
            s, t = env.scene_idx[idx], env.t[idx]
            sc = _VelocityScene(env.scene, s, t) if self.velocity else env.scene
            score = rule_scores(sc, s, t, env.state[idx, :3], cand, env.cfg.plan)
            # ties (many candidates score 1) broken at random, not towards candidate 0
            return cand, score + 1e-6 * np.random.default_rng([a.seed, int(t[0])]).random(score.shape)

    selectors = [(GeneratorPlanner(gen, cfg.candidates, cfg.sample_steps, seed=0, name="IL (random candidate)"),
                  "uniform"),
                 (RuleRanked("rule, logged futures", False), "argmax"),
                 (RuleRanked("rule, constant velocity", True), "argmax")]
    for path in a.discriminator:
        d = load_discriminator(path).eval()
        selectors.append((GeneratorPlanner(gen, cfg.candidates, cfg.sample_steps, seed=0, discriminator=d,
                                           name=f"D {path}"), "argmax"))
    rolls, seconds = [], {}
    for planner, select in selectors:
        t0 = time.perf_counter()
        roll, _ = policy_table(scene, provider, planner, env_cfg, select, 1000, objective, cfg.env_batch)
        rolls.append(roll)
        seconds[planner.name] = round(time.perf_counter() - t0, 1)
    tab = metrics_table(pd.concat(rolls, ignore_index=True))
    out = {"dataset": a.dataset, "generator": a.generator, "clips_per_objective": a.clips, "seed": a.seed,
           "seconds": seconds, "selectors": {}}
    for name in seconds:
        s = tab[(tab.planner == name) & (tab.clips == "safety")].iloc[0]
        e = tab[(tab.planner == name) & (tab.clips == "efficiency")].iloc[0]
        out["selectors"][name] = {"safety CR": round(float(s["CR"]), 4), "safety AF-CR": round(float(s["AF-CR"]), 4),
                                  "safety Safety@1": round(float(s["Safety@1"]), 4),
                                  "efficiency EP-Mean": round(float(e["EP-Mean"]), 4),
                                  "efficiency EP@1.0": round(float(e["EP@1.0"]), 4)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
