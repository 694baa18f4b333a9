"""``rad2 rl``: joint TC-GRPO (discriminator) + OGO (generator) in BEV-Warp."""

from __future__ import annotations

from typing import Optional

import typer

from rad2cli.cli.common import DEVICE_HELP
from rad2cli.rl.config import RLConfig as _D  # light: option defaults come from the config


def rl_cmd(
    ctx: typer.Context,
    dataset: Optional[str] = typer.Option(None, "--dataset", help="Curated dataset NAME[@VERSION] (rad2 curate)."),
    generator: Optional[str] = typer.Option(None, "--generator", help="Pretrain run whose generator RL starts from."),
    group_size: int = typer.Option(_D.group_size, "--group-size", help="G: rollouts per clip (the advantage group)."),
    h_reuse: int = typer.Option(_D.h_reuse, "--h-reuse", help="Latched execution steps."),
    candidates: int = typer.Option(_D.candidates, "--candidates", "-M", help="Candidates per decision."),
    steps: Optional[int] = typer.Option(None, "--steps", "-K", help="DDIM steps (default the model's)."),
    clips_per_batch: int = typer.Option(_D.clips_per_batch, "--clips-per-batch", help="C: clips per batch (B = C x G)."),
    batches: Optional[int] = typer.Option(None, "--batches", help="Batches to train (default 40 unless --minutes)."),
    minutes: Optional[float] = typer.Option(None, "--minutes", help="Stop collecting after this many minutes."),
    segment_s: float = typer.Option(0.0, "--segment-s",
                                    help="Rollout length (s) from a random logged state of the clip; 0: whole clips."),
    branch: bool = typer.Option(_D.branch, "--branch",
                                help="Branched groups: G rollouts share a prefix and split at one decision."),
    credit_window: Optional[float] = typer.Option(
        None, "--credit-window", help="Credit a safety rollout's advantage only to its decisions from this long (s) "
                                      "before its worst-TTC step (default: every decision, as the paper)."),
    reward_mix: str = typer.Option(_D.reward_mix, "--reward-mix",
                                   help="Reward r_coll + r_eff (sum, paper) or by the clip's objective (objective)."),
    adv_scale: str = typer.Option(_D.adv_scale, "--adv-scale",
                                  help="Group advantages divided by the reward std (std, paper) or not (none)."),
    reward_ttc: str = typer.Option(_D.reward_ttc, "--reward-ttc",
                                   help="r_coll from the TTC to all agents (paper) or to those in front (at-fault)."),
    explore: str = typer.Option(_D.explore, "--explore",
                                help="Exploration: softmax-z (scores standardised over the M) or softmax."),
    temperature: float = typer.Option(_D.temperature, "--temperature", help="Exploration: p ~ exp(score / temperature)."),
    clip_eps: float = typer.Option(_D.clip_eps, "--clip-eps", help="PPO clip range epsilon."),
    filter_std: float = typer.Option(_D.filter_std, "--filter-std", help="Clip filtering: drop groups with reward std under this."),
    entropy_target: float = typer.Option(_D.entropy_target, "--entropy-target", help="Target mean Bernoulli entropy (nats)."),
    disc_lr: float = typer.Option(_D.disc_lr, "--disc-lr", help="Discriminator learning rate."),
    rule_mix: float = typer.Option(_D.rule_mix, "--rule-mix",
                                   help="Weight of a supervised anchor of D to the rule labels at the buffer's decisions (0: off, the paper)."),
    disc_steps: int = typer.Option(_D.disc_steps, "--disc-steps", help="Discriminator steps per batch."),
    disc_minibatch: int = typer.Option(_D.disc_minibatch, "--disc-minibatch", help="Decisions per discriminator step."),
    ratio: str = typer.Option(_D.ratio, "--ratio",
                              help="Clipped ratio of: selection (softmax probability among the M) or score (D's score)."),
    gamma_safe: float = typer.Option(_D.gamma_safe_s, "--gamma-safe", help="OGO: compress decisions with TTC under this (s)."),
    rho_compress: float = typer.Option(_D.rho_compress, "--rho-compress", help="OGO travel scale when compressing (< 1)."),
    rho_extend: float = typer.Option(_D.rho_extend, "--rho-extend", help="OGO travel scale when extending (> 1)."),
    gen_lr: float = typer.Option(_D.gen_lr, "--gen-lr", help="Generator learning rate."),
    extend_efficiency_only: bool = typer.Option(_D.extend_efficiency_only, "--extend-efficiency-only",
                                                help="OGO: extend only decisions of efficiency clips."),
    extend_ttc: float = typer.Option(_D.extend_ttc_s, "--extend-ttc", help="OGO: extend only with min TTC at least this (s)."),
    lag_m: float = typer.Option(_D.lag_m, "--lag-m", help="OGO: extend plans travelling less than the log over the horizon by more than this (m)."),
    ogo_targets: str = typer.Option(_D.ogo_targets, "--ogo-targets", help="OGO fine-tunes on all buffer decisions (the executed plan where no rule applies) or only the retimed ones."),
    il_weight: float = typer.Option(_D.il_weight, "--il-weight", help="Weight of the imitation loss mixed into OGO."),
    eval_every: int = typer.Option(_D.eval_every, "--eval-every", help="Evaluate every N batches."),
    eval_clips: Optional[int] = typer.Option(None, "--eval-clips", help="Eval clips per objective (default all)."),
    val_clips: int = typer.Option(_D.val_clips, "--val-clips", help="Validation clips per objective (from train)."),
    agents: str = typer.Option(_D.agents, "--agents", help="Other road users: log or idm."),
    no_disc_rl: bool = typer.Option(False, "--no-disc-rl", help="Do not train the discriminator by TC-GRPO (the --rule-mix anchor still trains it unless 0)."),
    ogo: bool = typer.Option(_D.ogo, "--ogo/--no-ogo",
                             help="Fine-tune the generator by OGO (full RAD-2; off by default: less safe on the validation share, README 'Joint RL')."),
    no_il_mix: bool = typer.Option(False, "--no-il-mix", help="OGO without the imitation loss."),
    no_filter: bool = typer.Option(False, "--no-filter", help="Keep every group (no clip filtering)."),
    no_entropy: bool = typer.Option(False, "--no-entropy", help="No adaptive entropy bonus."),
    baselines: bool = typer.Option(_D.baselines, "--baselines/--no-baselines",
                                   help="Evaluate the baselines at the end (--baselines with --resume adds them to a run made without)."),
    disc_pairwise: bool = typer.Option(_D.disc_pairwise, "--disc-pairwise/--no-disc-pairwise",
                                       help="Give D candidate-agent clearance features (not in the paper's D)."),
    scorer_steps: int = typer.Option(_D.scorer_steps, "--scorer-steps",
                                     help="Supervised scorer: optimiser steps (baseline and --disc-init scorer)."),
    scorer_lr: float = typer.Option(_D.scorer_lr, "--scorer-lr", help="Supervised scorer: learning rate."),
    scorer_clips: int = typer.Option(_D.scorer_clips, "--scorer-clips", help="Supervised scorer: train clips rolled out."),
    disc_init: str = typer.Option(_D.disc_init, "--disc-init", help="Discriminator init: head (from G), random, or scorer (the supervised rule-based scorer)."),
    backend: str = typer.Option(_D.backend, "--backend", help="Where rollout collection runs: local or ray (Ray workers)."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", metavar="ADDR",
                                              help="Ray cluster to join (default with --backend ray: a local instance)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Ray workers, one CPU each (default: all CPUs Ray offers)."),
    clips_per_task: int = typer.Option(_D.clips_per_task, "--clips-per-task",
                                       help="Clips per rollout task (the unit of parallel work on Ray; results depend on it, not on the backend)."),
    device: str = typer.Option(_D.device, "--device", help=DEVICE_HELP + " A resumed run keeps its own unless given."),
    seed: int = typer.Option(0, "--seed"),
    resume: Optional[str] = typer.Option(None, "--resume", help="Continue an rl run from its last state."),
):
    """Train the planner in closed loop: TC-GRPO for D, OGO for G.

    Prints the paper's Tab. 1 layout (safety metrics on safety/eval, efficiency on
    efficiency/eval) for RAD-2 against IL, an untrained and a supervised scorer, and PDM."""
    import sys

    from rad2cli.cli.common import console
    from rad2cli.cli.progress import progress, progress_events
    from rad2cli.errors import Rad2InputError
    from rad2cli.rl.config import RLConfig
    from rad2cli.rl.train import train_rl
    from rad2cli.sim.results import print_table

    if resume is None and (dataset is None or generator is None):
        raise Rad2InputError("give --dataset and --generator (or --resume RUN)", field="dataset")
    cfg = RLConfig(group_size=group_size, h_reuse=h_reuse, candidates=candidates, sample_steps=steps,
                   clips_per_batch=clips_per_batch, batches=batches if (batches or minutes) else 40, minutes=minutes,
                   segment_s=segment_s or None, branch=branch, credit_window_s=credit_window, adv_scale=adv_scale, reward_mix=reward_mix, reward_ttc=reward_ttc, explore=explore, temperature=temperature, clip_eps=clip_eps, filter_std=filter_std, entropy_target=entropy_target,
                   disc_lr=disc_lr, rule_mix=rule_mix, disc_steps=disc_steps, disc_minibatch=disc_minibatch, ratio=ratio, gamma_safe_s=gamma_safe, rho_compress=rho_compress,
                   rho_extend=rho_extend, gen_lr=gen_lr, lag_m=lag_m, ogo_targets=ogo_targets, extend_ttc_s=extend_ttc, extend_efficiency_only=extend_efficiency_only, il_weight=il_weight, eval_every=eval_every, eval_clips=eval_clips,
                   val_clips=val_clips, agents=agents, disc_rl=not no_disc_rl, ogo=ogo, il_mix=not no_il_mix,
                   filter=not no_filter, entropy=not no_entropy, baselines=baselines, disc_init=disc_init, scorer_steps=scorer_steps, scorer_clips=scorer_clips, scorer_lr=scorer_lr,
                   disc_pairwise=disc_pairwise, backend=backend, ray_address=ray_address, workers=workers,
                   clips_per_task=clips_per_task, device=device)
    if resume is not None:  # the resumed run's settings, except those given on this command line
        from dataclasses import fields, replace

        from typer._click.core import ParameterSource

        from rad2cli.tracking.runs import find_run

        old = find_run(resume).get("config") or {}
        given = {p for p in ctx.params if ctx.get_parameter_source(p) == ParameterSource.COMMANDLINE}
        names = {f.name for f in fields(RLConfig)}
        keep = {k: (tuple(v) if isinstance(v, list) else v) for k, v in old.items() if k in names}
        cfg = replace(RLConfig(**keep), **{k: getattr(cfg, k) for k in _FLAG_FIELDS if _FLAG_FIELDS[k] in given})
    with progress("rl") as prog:
        on_event = progress_events(prog, "rl", "batch", "batch",
                                   lambda e: f"reward {e['rollout/reward_mean']:.2f} CR {e['rollout/collision_rate']:.2f}")
        run_id, table, head = train_rl(dataset, generator, cfg, seed=seed, resume=resume, on_event=on_event,
                                       argv=sys.argv)
    con = console()
    print_table(head, title=f"RL — run {run_id} (safety/eval | efficiency/eval)", console=con)
    con.print(f"view: rad2 view {run_id}")


_FLAG_FIELDS = {  # RLConfig field -> the CLI parameter that sets it
    "group_size": "group_size", "h_reuse": "h_reuse", "candidates": "candidates", "sample_steps": "steps",
    "clips_per_batch": "clips_per_batch", "batches": "batches", "minutes": "minutes", "segment_s": "segment_s",
    "branch": "branch", "credit_window_s": "credit_window", "adv_scale": "adv_scale", "reward_mix": "reward_mix",
    "explore": "explore", "reward_ttc": "reward_ttc", "temperature": "temperature",
    "clip_eps": "clip_eps", "filter_std": "filter_std", "entropy_target": "entropy_target", "disc_lr": "disc_lr",
    "rule_mix": "rule_mix",
    "disc_steps": "disc_steps", "disc_minibatch": "disc_minibatch", "ratio": "ratio", "gamma_safe_s": "gamma_safe", "rho_compress": "rho_compress",
    "rho_extend": "rho_extend", "gen_lr": "gen_lr", "lag_m": "lag_m", "ogo_targets": "ogo_targets", "extend_ttc_s": "extend_ttc", "extend_efficiency_only": "extend_efficiency_only", "il_weight": "il_weight", "eval_every": "eval_every", "eval_clips": "eval_clips",
    "val_clips": "val_clips", "agents": "agents", "disc_rl": "no_disc_rl", "ogo": "ogo", "il_mix": "no_il_mix",
    "filter": "no_filter", "entropy": "no_entropy", "baselines": "baselines", "disc_init": "disc_init", "scorer_steps": "scorer_steps", "scorer_clips": "scorer_clips", "scorer_lr": "scorer_lr", "disc_pairwise": "disc_pairwise",
    "backend": "backend", "ray_address": "ray_address", "workers": "workers", "clips_per_task": "clips_per_task",
    "device": "device",
}


def register(root: typer.Typer) -> None:
    root.command("rl")(rl_cmd)
