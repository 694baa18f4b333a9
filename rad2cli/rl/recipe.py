"""``RLRecipe``: the joint RL recipe's state and phases (paper Sec. 3.3, "RL implementation
details"); :func:`rad2cli.rl.train.train_rl` drives it batch by batch.

setup → (collect → update_discriminator → update_generator → evaluate)* → final tables.
Everything random derives from the run seed and the batch index, so ``--resume``
continues exactly.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from rad2cli.events import emit
from rad2cli.rl.config import RLConfig
from rad2cli.rl.scorer import find_scorer
from rad2cli.rl.tables import composite, policy_table, selection_score


class RLRecipe:
    """setup → (collect → update_discriminator → update_generator → evaluate)* → finish."""

    def __init__(self, dataset: str, generator_run: str, cfg: RLConfig, seed: int, run, on_event=None, *,
                 backend=None, dataset_path: str | None = None):
        from rad2cli.models.device import resolve_device

        self.cfg, self.seed, self.run, self.on_event = cfg, seed, run, on_event
        self.device = resolve_device(cfg.execution.device)
        self.dataset_ref, self.generator_run = dataset, generator_run
        self.backend, self.dataset_path, self.disc_arch = backend, dataset_path, None
        self.gen_ref = None  # the generator's weights in Ray's object store, put again only when they change

    # ------------------------------------------------------------------ setup
    def setup(self, data, gen, ckpt_path: Path) -> None:
        from rad2cli.models.discriminator import Discriminator
        from rad2cli.sim.bev import RasterProvider
        from rad2cli.sim.env import EnvConfig
        from rad2cli.sim.scene import pack_scenes

        c = self.cfg
        self.gen, self.generator_ckpt = gen, ckpt_path
        self.pretrained = copy.deepcopy(gen).eval()
        self.env_cfg = EnvConfig(h_reuse=c.h_reuse, agents=c.agents, plan=gen.plan_cfg, obs=gen.obs_cfg, bev=gen.bev_cfg)
        # OGO's trigger reads the TTC to the agents ahead; the evaluations need none of it
        self.collect_env = replace(self.env_cfg, ttc_front=True) if c.ogo else self.env_cfg
        torch.manual_seed(self.seed)
        # built on the CPU, then moved: the same initial weights on every device
        disc = Discriminator(replace(gen.cfg, disc_pairwise=c.disc_pairwise, disc_encoder=c.disc_encoder),
                             gen.plan_cfg, gen.obs_cfg, gen.bev_cfg).to(self.device)
        if c.disc_init == "head":
            disc.init_from_generator(gen)
        # a shared D's updates read the current G's tokens; the untrained D and the scorer read the pretrained G's
        self.disc = disc.attach_encoder(gen).eval()
        self.untrained = copy.deepcopy(disc).attach_encoder(self.pretrained).eval()
        self.disc_opt = torch.optim.AdamW(self.disc.parameters(), lr=c.disc_lr, weight_decay=1e-4)
        self.gen_opt = torch.optim.AdamW(self.gen.parameters(), lr=c.gen_lr, weight_decay=1e-4)
        self.lam = c.entropy_lambda0
        self.split = data
        self.objective = {cid: o for o, ids in (("safety", data["safety/train"] + data["safety/val"] + data["safety/eval"]),
                                                ("efficiency", data["efficiency/train"] + data["efficiency/val"]
                                                 + data["efficiency/eval"])) for cid in ids}
        clips = data["clips"]
        train_ids = data["safety/train"] + data["efficiency/train"]
        self.train_scene = pack_scenes([clips[i] for i in train_ids])
        self.train_obj = np.array([0] * len(data["safety/train"]) + [1] * len(data["efficiency/train"]))
        self.val_scene = pack_scenes([clips[i] for i in data["safety/val"] + data["efficiency/val"]])
        self.eval_scene = pack_scenes([clips[i] for i in data["safety/eval"] + data["efficiency/eval"]])
        self.scenes = {"train": self.train_scene, "val": self.val_scene, "eval": self.eval_scene}
        # reference-raster caches: the train set is re-observed every update, val/eval only at evaluations
        # (3 × the 2 GB default cache made an RL run peak near 8 GB)
        self.providers = {k: RasterProvider(gen.bev_cfg, cache_bytes=b)
                          for k, b in (("train", 1536 << 20), ("val", 256 << 20), ("eval", 512 << 20))}
        from rad2cli.rl.buffer import DecisionBuffer

        self.buffer = DecisionBuffer(c.buffer_batches)
        self.batch = 0
        self.best = -np.inf
        self.history: list[dict] = []
        self.scorer = None
        if c.disc_init == "scorer":
            self.disc.load_state_dict(self.supervised_scorer("the discriminator's initialisation").state_dict())

    def rng(self, *tag) -> np.random.Generator:
        """A generator for (seed, batch, tag): all randomness of a batch derives from it."""
        return np.random.default_rng([self.seed, self.batch, *tag])

    def planner(self, gen, disc, name):
        from rad2cli.models.planner import GeneratorPlanner

        return GeneratorPlanner(gen, self.cfg.candidates, self.cfg.sample_steps, seed=self.seed, discriminator=disc,
                                name=name, sampler=self.cfg.sampler)

    # ------------------------------------------------------------------ 1-2 collect
    def collect(self) -> dict[str, float]:
        """Roll out this batch's groups, score them, push the kept decisions to the buffer."""
        from rad2cli.rl.collect import collect_metrics, decision_advantages, decision_batch, draw_groups, score_groups
        from rad2cli.rl.credit import chosen_label_z, label_signal_metrics, oracle_advantages
        from rad2cli.rl.rollouts import collect_batch

        c = self.cfg
        t0 = time.perf_counter()
        groups = draw_groups(self.rng(1), self.train_obj, c.clips_per_batch, c.group_size, self.batch)
        remote = self.remote_collection() if self.backend is not None and self.backend.name != "local" else None
        res = collect_batch(self.train_scene, groups.scene_idx, groups.rollout_idx, c.selector,
                            self.collect_env, self.seed, c.clips_per_task,
                            local=(self.planner(self.gen, self.disc, "rad2"), self.providers["train"]), remote=remote)
        seconds = time.perf_counter() - t0
        is_safety = self.train_obj[groups.scene_idx] == 0
        rw, ga, keep_env = score_groups(res, groups, is_safety, c)
        adv = decision_advantages(res, rw, ga, groups, is_safety, c)
        branched = c.credit == "branch"  # every decision may be branched, whatever its group did
        batch = decision_batch(res, adv, np.ones_like(keep_env) if branched else keep_env, groups, self.train_obj,
                               self.batch, c.h_reuse)
        extra = self.branch(batch, res.decision_log.scores) if branched else {}
        if branched:
            batch = extra.pop("batch")
        t1 = time.perf_counter()
        labels = self.rule_labels("train", batch) if len(batch["step"]) else np.zeros((0, c.candidates))
        signal = label_signal_metrics(batch["advantage"], chosen_label_z(labels, batch["chosen"]), batch["objective"],
                                      chosen_label_z(labels, None))
        if c.credit.startswith("oracle"):  # privileged controls: the teacher's verdict replaces the rollout's
            batch["advantage"] = oracle_advantages(c.credit, labels, batch["chosen"])
        self.add_targets(batch, labels)
        if len(batch["step"]):
            self.buffer.push(batch)
        m = collect_metrics(res, rw, ga, keep_env, groups, self.train_obj, seconds, batch["advantage"])
        return {**m, **signal, **extra, "time/targets_s": time.perf_counter() - t1}

    def branch(self, batch: dict, scores: np.ndarray) -> dict:
        """``credit`` "branch": ``branch_decisions`` of the batch's decisions (all of its
        rollouts' decisions, their behaviour ``scores`` (D, M)) driven on ``branch_group``
        candidates each from their own state (:mod:`rad2cli.rl.branch`); {"batch": the
        informative ones with their branch advantages (each decision one weight; with
        ``branch_objective`` "group" also every branched candidate's index, behaviour
        probability, mass and advantage (D, K)), and the ``branch/`` metrics}."""
        from rad2cli.rl.branch import branch_advantages, branch_rewards, group_advantages, group_masses, pick_branches

        c = self.cfg
        t0 = time.perf_counter()
        rows, cand = pick_branches(self.rng(4), batch["chosen"], c.candidates, c.branch_decisions, c.branch_group)
        sub = {k: v[rows] for k, v in batch.items()}
        plans = sub["candidates"][np.arange(len(rows))[:, None], cand]
        r, steps = branch_rewards(self.train_scene, self.env_cfg, sub["scene_idx"], sub["step"], sub["pose"],
                                  sub["motion"], plans, sub["objective"] == 0, c)
        adv, informative = branch_advantages(r, sub["objective"])
        sub["advantage"], sub["weight"] = adv, np.ones(len(rows))
        if c.branch_objective == "group":
            old = c.selector.probabilities(scores[rows])[np.arange(len(rows))[:, None], cand]
            mass = group_masses(old, c.candidates)
            sub.update(branch_idx=cand, branch_old_prob=old, branch_mass=mass,
                       branch_adv=group_advantages(r, mass, sub["objective"])[0])
        out = {k: v[informative] for k, v in sub.items()}
        m = {"batch": out, "branch/env_steps": float(steps), "branch/decisions": float(len(rows)),
             "branch/informative_share": float(informative.mean()) if len(rows) else 0.0,
             "time/branch_s": time.perf_counter() - t0}
        for o, name in ((0, "safety"), (1, "efficiency")):
            part = sub["objective"] == o
            if part.any():
                m[f"branch/{name}/informative_share"] = float(informative[part].mean())
        return m

    def add_targets(self, batch: dict, labels: np.ndarray) -> None:
        """OGO's pace signal (the logged expert's travel over the horizon) and, with the
        anchor on, the rule labels (D, M) of the kept decisions."""
        from rad2cli.rl.collect import chosen_plans
        from rad2cli.rl.ogo import pace_lag
        from rad2cli.sim.observation import logged_future

        sk, tk = batch["scene_idx"], batch["step"]
        exp_fut, exp_mask = logged_future(self.train_scene, sk, tk, self.train_scene.ego_log[sk, tk], self.gen.plan_cfg)
        batch["lag"], batch["expert_travel"] = pace_lag(chosen_plans(batch, np.arange(len(sk))), exp_fut.numpy(),
                                                        exp_mask.numpy())
        if self.cfg.rule_mix > 0:
            batch["rule_label"] = labels.astype(np.float32)

    def rule_labels(self, scene_key: str, data) -> np.ndarray:
        """Rule labels (D, M) of decisions ``data`` from the source ``RLConfig.labels``."""
        from rad2cli.rl.scorer import decision_labels

        return decision_labels(self.scenes[scene_key], data, self.gen.plan_cfg, self.env_cfg.obs, self.cfg.labels,
                               self.cfg.off_road)

    def remote_collection(self):
        """(backend, dataset path, planner spec) for this batch's tasks on Ray: the weights
        go into the object store once; workers rebuild the planner from the checkpoints."""
        from rad2cli.rl.rollouts import put_weights
        from rad2cli.engine.closed_loop import PlannerSpec

        c = self.cfg
        if self.disc_arch is None:  # the discriminator's architecture, for workers to build it once
            from rad2cli.models.checkpoint import save_checkpoint

            self.disc_arch = save_checkpoint(self.disc, self.run.checkpoints_dir / "discriminator_arch.safetensors",
                                             {"run": self.run.id, "batch": self.batch})
        ref, self.gen_ref, version = put_weights(self.backend, self.gen, self.disc, self.gen_ref)
        spec = PlannerSpec("generator", checkpoint=str(Path(self.generator_ckpt).resolve()), candidates=c.candidates,
                           steps=c.sample_steps, discriminator=str(Path(self.disc_arch).resolve()), label="rad2",
                           weights=ref, weights_version=version)
        return self.backend, self.dataset_path, spec

    def observe(self, scene_key: str, data, rows):
        """Observations of decisions ``rows`` of ``data``, re-warped from their keys (with
        reactive agents, from the agent inputs the decisions recorded)."""
        from rad2cli.sim.env import observe_at

        agent_obs = None
        if data.get("agent_feats") is not None:
            agent_obs = tuple(data[k][rows] for k in ("agent_feats", "agent_kind", "agent_mask"))
        return observe_at(self.scenes[scene_key], self.providers[scene_key], data["scene_idx"][rows], data["step"][rows],
                          data["pose"][rows], data["motion"][rows], self.env_cfg.obs, agent_obs=agent_obs)

    # ------------------------------------------------------------------ 3 discriminator
    def update_discriminator(self) -> dict[str, float]:
        """``disc_steps`` steps on balanced samples of the whole buffer (rad2cli.rl.disc_update)."""
        from rad2cli.rl.disc_update import AgeStats, disc_terms, term_grad_norms
        from rad2cli.rl.entropy import lambda_step

        c = self.cfg
        if not (c.disc_rl or c.rule_mix > 0) or len(self.buffer) == 0:
            return {}
        t0 = time.perf_counter()
        data = self.buffer.all()
        rng = self.rng(2)
        torch.manual_seed(int(rng.integers(2**31)))
        logs, grads, ages = [], [], AgeStats(c.buffer_batches)
        params = [p for p in self.disc.parameters() if p.requires_grad]
        prox = np.full(data["branch_idx"].shape, np.nan) if c.ratio_ref == "proximal" else None
        self.disc.train()
        for i in range(c.disc_steps):
            rows = self.buffer.sample(c.disc_minibatch, rng)
            t = disc_terms(self.disc, self.observe("train", data, rows), data, rows, c, self.lam, self.batch, prox)
            if c.grad_terms_every and i % c.grad_terms_every == 0:
                grads.append(term_grad_norms(t, params, c))
            self.disc_opt.zero_grad(set_to_none=True)
            t.loss.backward()
            gn = torch.nn.utils.clip_grad_norm_(self.disc.parameters(), 1.0)
            self.disc_opt.step()
            if c.entropy:
                self.lam = lambda_step(self.lam, t.h_bar, c.entropy_target, c.entropy_lr, math.log(c.entropy_beta_max))
            ages.add(self.batch - data["batch"][rows], t.pg.ratio, c.clip_eps)
            pg = t.pg
            logs.append({"disc/loss": float(pg.loss.detach()), "disc/objective": pg.objective,
                         "disc/ratio_mean": pg.ratio_mean, "disc/clip_fraction": pg.clip_fraction,
                         "disc/approx_kl": pg.approx_kl, "disc/entropy": pg.entropy, "disc/beta": t.beta,
                         "disc/lambda": self.lam, "disc/grad_norm": float(gn), "disc/rule_bce": float(t.anchor.detach()),
                         "disc/neg_overshoot_share": pg.neg_overshoot_share,
                         "disc/ratio_max_dev": float((pg.ratio - 1).abs().max()),
                         "disc/score_spread": t.score_spread})
        self.disc.eval()
        m = {k: float(np.mean([lg[k] for lg in logs])) for k in logs[0]}
        if grads:
            keys = dict.fromkeys(k for g in grads for k in g)  # a term's halves cosine may be missing on a step
            m.update({k: float(np.mean([g[k] for g in grads if k in g])) for k in keys})
        m.update(ages.metrics())
        m["time/disc_update_s"] = time.perf_counter() - t0
        return m

    # ------------------------------------------------------------------ 4 generator (OGO)
    def expert_samples(self, n: int, rng):
        """Observations at logged poses and the logged futures of n random train (clip, step)s."""
        from rad2cli.sim.env import observe_at
        from rad2cli.sim.observation import logged_future
        from rad2cli.sim.scene import ego_motion_from_log

        sc = self.train_scene
        s = rng.integers(0, sc.num_clips, n)
        per_wp = int(round(self.gen.plan_cfg.waypoint_dt_s / sc.dt))
        t = (rng.random(n) * np.maximum(sc.num_steps[s] - per_wp, 1)).astype(np.int64)
        pose = sc.ego_log[s, t]
        obs = observe_at(sc, self.providers["train"], s, t, pose, ego_motion_from_log(sc, s, t), self.env_cfg.obs)
        target, mask = logged_future(sc, s, t, pose, self.gen.plan_cfg)
        return obs, target, mask

    def update_generator(self) -> dict[str, float]:
        from rad2cli.rl.collect import chosen_plans
        from rad2cli.rl.ogo import extension_ratio, horizon_travel, ogo_labels, retime

        c = self.cfg
        if not c.ogo or not self.buffer.full_turnover:
            return {}
        t0 = time.perf_counter()
        data = self.buffer.all()
        labels = ogo_labels(data["min_ttc"], data["lag"], c.gamma_safe_s, c.lag_m, c.extend_ttc_s)
        # every decision is a target (the executed plan where no rule applies): fine-tuned on the
        # retimed decisions alone, G generalised their direction to every state (docs/rl.md)
        rows = np.arange(len(labels))
        m = {"ogo/compressed_share": float((labels < 0).mean()), "ogo/extended_share": float((labels > 0).mean())}
        if len(rows) == 0:
            return m
        plan = chosen_plans(data, rows).astype(np.float64)
        ext = extension_ratio(horizon_travel(plan), data["expert_travel"][rows], c.rho_extend)
        ratio = np.where(labels[rows] < 0, c.rho_compress, np.where(labels[rows] > 0, ext, 1.0))
        targets, _ = retime(plan, ratio, self.gen.plan_cfg.waypoint_dt_s)
        rng = self.rng(3)
        tg = torch.Generator().manual_seed(int(rng.integers(2**31)))
        self.gen.train()
        op_l, il_l = [], []
        for _ in range(c.gen_steps):
            pick = rng.choice(len(rows), size=min(c.gen_minibatch, len(rows)), replace=False)
            obs = self.observe("train", data, rows[pick])
            loss, logs = self.gen.finetune_loss(obs, torch.from_numpy(targets[pick].astype(np.float32)), generator=tg)
            op_l.append(logs["loss"])
            if c.il_mix:
                eo, et, em = self.expert_samples(c.gen_minibatch, rng)
                il, ilogs = self.gen.loss(eo, et, em, generator=tg)
                loss = loss + c.il_weight * il
                il_l.append(ilogs["loss"])
            self.gen_opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.gen.parameters(), 1.0)
            self.gen_opt.step()
        self.gen.eval()
        self.gen_ref = None  # new generator weights: Ray workers get them with the next batch
        m.update({"ogo/loss": float(np.mean(op_l)), "ogo/targets": float(len(rows)),
                  "time/gen_update_s": time.perf_counter() - t0})
        if il_l:
            m["ogo/il_loss"] = float(np.mean(il_l))
        return m

    # ------------------------------------------------------------------ 5 evaluate
    def evaluate_policy(self, which: str, gen, disc, name: str, select="argmax", trace=0):
        from rad2cli.sim.results import metrics_table

        roll, traces = policy_table(self.scenes[which], self.providers[which], self.planner(gen, disc, name), self.env_cfg, select, self.seed + 1000,
                                    self.objective, self.cfg.env_batch, trace)
        return metrics_table(roll), roll, traces

    def periodic_eval(self) -> dict[str, float]:
        t0 = time.perf_counter()
        mv, rv, _ = self.evaluate_policy("val", self.gen, self.disc, "rad2")
        # the selecting score as the config reads the road, and always with off-road as unsafe, so runs that differ in
        # ``off_road`` compare on one scale
        on_road = selection_score(rv, "rad2", "fail")
        score = on_road if self.cfg.off_road == "fail" else composite(mv, "rad2")
        me, _, _ = self.evaluate_policy("eval", self.gen, self.disc, "rad2")
        m = {"val/composite": score, "val/composite_on_road": on_road}
        for prefix, table, parts, keys in (
                ("val", mv, ("safety", "efficiency"), ("CR", "Safety@1", "EP-Mean", "EP@1.0", "OR")),
                ("eval", me, ("all", "safety", "efficiency"),
                 ("CR", "AF-CR", "Safety@1", "EP-Mean", "EP@1.0", "OR", "reward"))):
            for part in parts:
                r = table[(table.planner == "rad2") & (table.clips == part)]
                if len(r):
                    m.update({f"{prefix}/{part}/{k}": float(r[k].iloc[0]) for k in keys})
        if score > self.best:
            self.best = score
            self.save_weights("best")
            m["val/best"] = 1.0
        m["time/eval_s"] = time.perf_counter() - t0
        self.history.append({"batch": self.batch, **m})
        return m

    # ------------------------------------------------------------------ checkpoints
    def save_weights(self, tag: str) -> None:
        from rad2cli.models.checkpoint import save_checkpoint

        ck = self.run.checkpoints_dir
        extra = {"run": self.run.id, "batch": self.batch}
        save_checkpoint(self.gen, ck / f"generator_{tag}.safetensors", extra)
        if self.disc.shared:  # the generator whose scene tokens it reads (rad2 eval pairs them by tag)
            extra = {**extra, "scene_encoder": f"generator_{tag}.safetensors"}
        save_checkpoint(self.disc, ck / f"discriminator_{tag}.safetensors", extra)

    def save_state(self) -> None:
        from rad2cli.models.checkpoint import save_training_state

        ck = self.run.checkpoints_dir
        buf = self.buffer.state()
        # weights travel inside the one atomic state file: a kill between two writes cannot tear a checkpoint
        state = {"gen": self.gen.state_dict(), "disc": self.disc.state_dict(),
                 "disc_opt": self.disc_opt.state_dict(), "gen_opt": self.gen_opt.state_dict(), "lam": self.lam,
                 "batch": self.batch, "best": float(self.best), "pushed": buf["pushed"],
                 "buffer": [{k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in b.items()} for b in buf["batches"]],
                 "history": json.dumps(self.history)}
        save_training_state(ck / "training_state.pt", state)  # atomic; a full disk is a one-line error
        self.save_weights("last")

    STATE_KEYS = ("disc_opt", "gen_opt", "lam", "batch", "best")
    """Keys every training state holds (:meth:`load_state` refuses one without them)."""

    def load_state(self, folder: Path, state: dict | None = None) -> None:
        """Restore from ``folder``'s training state (``state``: that state, already read)."""
        from rad2cli.models.checkpoint import load_discriminator, load_generator, read_training_state

        st = state if state is not None else read_training_state(folder / "training_state.pt", RLRecipe.STATE_KEYS)
        if "gen" in st:
            self.gen.load_state_dict(st["gen"])
            self.disc.load_state_dict(st["disc"])
        else:  # states written before the weights moved into them
            self.gen.load_state_dict(load_generator(folder / "generator_last.safetensors").state_dict())
            self.disc.load_state_dict(load_discriminator(folder / "discriminator_last.safetensors").state_dict())
        self.disc_opt.load_state_dict(st["disc_opt"])
        self.gen_opt.load_state_dict(st["gen_opt"])
        self.lam, self.batch, self.best = float(st["lam"]), int(st["batch"]), float(st["best"])
        self.buffer.load({"pushed": st["pushed"], "batches": [{k: v.numpy() for k, v in b.items()}
                                                              for b in st["buffer"]]})
        self.history = json.loads(st["history"])

    # ------------------------------------------------------------------ finish
    def final_tables(self) -> tuple[pd.DataFrame, pd.DataFrame, list]:
        """Best and last policies plus baselines on the eval subsets."""
        from rad2cli.models.checkpoint import load_discriminator, load_generator
        from rad2cli.sim.planners import make_planner
        from rad2cli.sim.results import metrics_table

        ck = self.run.checkpoints_dir
        rolls, traces = [], []
        _, r, tr = self.evaluate_policy("eval", self.gen, self.disc, "rad2 (last)", trace=4)
        rolls.append(r)
        traces += tr
        if (ck / "generator_best.safetensors").is_file():
            g = load_generator(ck / "generator_best.safetensors", self.device)
            d = load_discriminator(ck / "discriminator_best.safetensors", self.device)
            rolls.append(self.evaluate_policy("eval", g.eval(), d.eval(), "rad2 (best)")[1])
        if self.cfg.baselines:
            emit(self.on_event, "status", text="baselines: IL, untrained discriminator, supervised scorer, PDM")
            rolls.append(self.evaluate_policy("eval", self.pretrained, None, "IL (random candidate)", select="uniform")[1])
            rolls.append(self.evaluate_policy("eval", self.pretrained, self.untrained, "G + untrained D")[1])
            scorer = self.supervised_scorer("a baseline")
            rolls.append(self.evaluate_policy("eval", self.pretrained, scorer, "G + supervised scorer")[1])
            pdm_roll, _ = policy_table(self.eval_scene, self.providers["eval"], make_planner("pdm"), self.env_cfg,
                                       "argmax", self.seed + 1000, self.objective, self.cfg.env_batch)
            rolls.append(pdm_roll)
        roll = pd.concat(rolls, ignore_index=True)
        tables = metrics_table(roll)
        return tables, roll, traces

    def supervised_scorer(self, why: str):
        """The supervised scorer of this run's key (:func:`scorer_key`): trained once, saved as
        ``checkpoints/scorer.safetensors``, and loaded from any rl run with the same key instead
        of trained again (ablation cells and seeds of a sweep share it; training is deterministic
        on CPU, so the weights are the ones training would give)."""
        from rad2cli.models.checkpoint import checkpoint_extra, load_discriminator, save_checkpoint

        if self.scorer is not None:
            return self.scorer
        key = (self.run.info.get("config") or {}).get("scorer_key")
        found = find_scorer(key) if key else None
        if found is not None:
            emit(self.on_event, "status", text=f"supervised scorer ({why}): reusing the one of run {found[0]}")
            scorer = copy.deepcopy(self.untrained)
            scorer.load_state_dict(load_discriminator(found[1]).state_dict())
            stats = checkpoint_extra(found[1]).get("stats") or {}
            self.run.update(scorer_from=found[0])
        else:
            emit(self.on_event, "status", text=f"supervised scorer ({why})")
            with torch.random.fork_rng():  # trained or reused, the rest of the run sees the same torch RNG
                scorer, stats = self.train_supervised_scorer()
        self.run.log_metrics(self.batch, stats)
        extra = {"run": found[0] if found else self.run.id, "key": key, "stats": stats}
        if scorer.shared:  # it reads the pretrained generator's scene tokens
            extra["scene_encoder"] = str(self.generator_ckpt)
        save_checkpoint(scorer, self.run.checkpoints_dir / "scorer.safetensors", extra)
        self.scorer = scorer.eval()
        return self.scorer

    def train_supervised_scorer(self):
        """Roll the pretrained generator out on ``scorer_clips`` train clips, label every
        candidate with its rule score, fit a copy of the untrained D to the labels; returns
        (scorer, its loss and label statistics)."""
        from rad2cli.rl.scorer import train_scorer
        from rad2cli.sim.rollout import run_closed_loop

        c = self.cfg
        rng = np.random.default_rng([self.seed, 99])
        rows = np.sort(rng.choice(self.train_scene.num_clips, size=min(c.scorer_clips, self.train_scene.num_clips),
                                  replace=False))
        planner = self.planner(self.pretrained, None, "scorer-data")
        res, _ = run_closed_loop(self.train_scene, planner, self.env_cfg, scene_idx=rows, select="uniform",
                                 seed=self.seed + 99, provider=self.providers["train"], record_candidates=True)
        log = res.decision_log
        data = {k: getattr(log, k) for k in ("scene_idx", "step", "pose", "motion", "candidates", "agent_feats",
                                             "agent_kind", "agent_mask")}
        labels = self.rule_labels("train", data)
        scorer = copy.deepcopy(self.untrained)
        losses = train_scorer(scorer, lambda r: self.observe("train", data, r), log, labels, c.scorer_steps,
                              c.scorer_lr, rng, batch=c.scorer_batch)
        return scorer, {"scorer/loss_first": float(losses[0]), "scorer/loss_last": float(losses[-1]),
                        "scorer/label_mean": float(labels.mean())}
