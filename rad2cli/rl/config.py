"""``RLConfig``: every knob of ``rad2 rl`` as a documented field (after TRL's GRPOConfig).

Values the paper leaves open were chosen from measurements on the embedded benchmark
(README, "Joint RL"); each is a flag.
"""

from __future__ import annotations

from dataclasses import dataclass

from rad2cli.errors import Rad2InputError
from rad2cli.sim.defaults import AGENTS, H_REUSE

DISC_INITS = ("head", "random", "scorer")
RATIOS = ("selection", "score")


@dataclass(frozen=True)
class RLConfig:
    """Joint TC-GRPO + OGO settings."""

    # -- collection --------------------------------------------------------------
    group_size: int = 4
    """G: rollouts per clip from the same initial state (the advantage group)."""
    clips_per_batch: int = 16
    """C: clips per batch (balanced between safety and efficiency); B = C × G environments."""
    h_reuse: int = H_REUSE
    """Latched execution steps."""
    candidates: int = 32
    """M candidates per decision."""
    sample_steps: int | None = None
    """DDIM steps K (None: the model's default)."""
    agents: str = AGENTS
    """Other road users ("log" or "idm")."""
    segment_s: float | None = None
    """Rollout length (s): a group's G rollouts start together from one logged state drawn
    uniformly from the clip and run this long; None: whole clips from their first step.
    Measured: 4 s segments rarely hold a conflict (rollout collision rate 0.01–0.1 against
    0.2–0.4 for whole clips; the policy's collisions come late, from its own drift), so
    whole clips are the default."""
    branch: bool = False
    """Branched groups: a clip's G rollouts share one random stream, so they take the same
    decisions up to a branch decision drawn uniformly over the clip, where each draws
    its own candidate; only the decisions from the branch on are trained (the shared
    prefix carries no contrast). A deviation from the paper's independent rollouts: the
    group's reward differences then come from where they diverge."""
    credit_window_s: float | None = None
    """Credit a safety rollout's advantage only to its decisions from this long (s) before
    its critical step (where r_coll is attained) up to it; a rollout that never came under
    T_max, to those around its group's critical steps (``rad2cli.rl.credit``). None: every
    decision, as the paper. A deviation aimed at the thin credit measured on whole clips."""
    reward_mix: str = "objective"
    """The rollout reward: r_coll + r_eff on every clip ("sum", the paper) or by the clip's
    curated objective, r_coll on safety clips and r_eff on efficiency clips ("objective")."""
    adv_scale: str = "std"
    """Group advantages divided by the group's reward std ("std", the paper) or left in
    reward units ("none", Dr. GRPO)."""
    explore: str = "softmax-z"
    """Exploration rule: "softmax-z" (p ∝ exp(z/τ), z = D's scores standardised over the
    M candidates: near-greedy however small the score gaps) or "softmax" (p ∝ exp(s/τ))."""
    reward_ttc: str = "all"
    """r_coll from the TTC to "all" agents (the paper) or to those in "front" of the
    ego's rear axle with only at-fault collisions (see ``RewardConfig.ttc_agents``)."""
    temperature: float = 0.25
    """τ of the exploration rule (z units for softmax-z, score units for softmax); 0.25
    scored best on the validation share of the values tried (0.25, 0.5, 1.0)."""
    batches: int | None = 40
    """Stop after this many batches (None: only the --minutes budget)."""
    minutes: float | None = None
    """Stop collecting after this many minutes (None: only --batches)."""
    buffer_batches: int = 8
    """FIFO buffer capacity (batches); the generator updates once per full turnover."""
    # -- TC-GRPO (discriminator) --------------------------------------------------
    disc_rl: bool = True
    """Train the discriminator with TC-GRPO (False: keep its initial weights)."""
    disc_pairwise: bool = True
    """Give D candidate–agent clearance features (``ModelConfig.disc_pairwise``, a deviation
    from the paper's D; ``--no-disc-pairwise``: the paper's D). The rule labels are decided
    by where each candidate meets each agent; from cross-attention over one [cls] token D
    learns that only roughly (argmax of the supervised scorer: safety CR 0.33 on train clips,
    against 0.26 for the rule itself with constant-velocity agents and 0.08 with the logged
    futures, ``benchmarks/selection_bounds.py``). Measured on the 3,000-clip benchmark with
    the rule anchor (validation share, seed 0, batches 8 / 16): safety CR 0.208 / 0.208,
    composite 2.271 / 2.208, against 0.292 / 0.208 and 2.062 / 2.167 without (README "Joint
    RL"). Before the anchor existed, pure TC-GRPO with them chased the fastest candidates
    sooner (validation safety CR 0.625 against 0.479 after 8 batches)."""
    disc_init: str = "scorer"
    """"head": the discriminator's encoders start from the generator's; "random": from scratch;
    "scorer": from the supervised rule-based scorer baseline (head init, then
    ``scorer_steps`` supervised steps on rule labels of ``scorer_clips`` train clips; a
    deviation: RL then fine-tunes a ranker that already knows the open-loop rules)."""
    clip_eps: float = 0.2
    """ε of the clipped ratio."""
    ratio: str = "selection"
    """What the clipped ratio is taken of: "selection", the probability softmax(s/τ) gave
    the chosen candidate among the decision's M (a ranking signal); "score", D's score of
    the chosen candidate alone (the paper's literal D_φ/D_φold, which measured here learns
    a state value instead of a ranking; see rad2cli.rl.losses)."""
    filter: bool = True
    """Drop groups whose reward std is under ``filter_std`` (clip filtering)."""
    filter_std: float = 0.02
    """Reward std threshold of clip filtering (reward units)."""
    disc_lr: float = 1e-4
    """AdamW learning rate of the discriminator: 1e-4 with the rule anchor (``rule_mix``, the
    setting measured over 3 seeds). Without it (``--rule-mix 0``) use 3e-5: D's scores of a
    decision's M candidates differ by ±0.002 at the start, so one AdamW step at 3e-4 moved
    97 % of the selection ratios outside [1 − ε, 1 + ε] (approx. KL 2.7: the clipped
    objective then trains on a few samples); 3e-5: 58 %, KL 0.40; 1e-5: 25 %, KL 0.04. 3e-5
    (batch means KL 0.02–0.09, clip fraction 0.1–0.3) held the best validation CR of pure RL."""
    rule_mix: float = 10.0
    """Weight of a supervised anchor in every discriminator step: binary cross-entropy of D's
    scores of all M candidates against their rule labels (``rad2cli.rl.scorer.rule_scores``,
    the supervised scorer's targets) at the buffer's own decisions, added to the TC-GRPO
    loss; 0: off (the paper). The discriminator's counterpart of OGO's imitation mix: the
    open-loop rules hold the ranking at the states the policy itself visits while RL moves
    it (with ``--no-disc-rl``, the anchor alone). Measured, 5 seeds, 16 batches at
    ``disc_lr`` 1e-4 (README "Joint RL"): safety CR 0.292 ± 0.034 with weight 10, against
    0.305 ± 0.045 for the anchor alone (more efficient: EP@1.0 0.69 against 0.62), 0.391 ±
    0.050 for the scorer D starts from and 0.536 ± 0.022 for IL; weight 1 (RL's share 10×
    larger) 0.383 on seed 0."""
    disc_minibatch: int = 64
    """Decisions per discriminator step (all M candidates of each are scored)."""
    disc_steps: int = 12
    """Discriminator steps per batch, each on a fresh balanced sample of the whole buffer."""
    entropy: bool = True
    """Adaptive entropy bonus β = exp(λ)·1[H̄ < target]."""
    entropy_target: float = 0.45
    """Target mean Bernoulli entropy of the chosen scores (nats; max ln 2 ≈ 0.693)."""
    entropy_lambda0: float = -2.0
    """Initial λ."""
    entropy_lr: float = 0.5
    """Learning rate of λ."""
    # -- OGO (generator) --------------------------------------------------------------
    ogo: bool = False
    """Fine-tune the generator on retimed targets once per buffer turnover (``--ogo``). Off
    by default: measured (3 seeds) the first generator update raised validation safety CR
    from 0.48 to 0.75–0.92 by speeding the generator up (progress ratio 1.0 → 1.2–1.5); with
    the targets mended (pace lag, capped extension, whole buffer) it still speeds G up over
    two updates (3,000-clip benchmark, 3 seeds: eval safety CR 0.50 against the scorer's
    0.44, at-fault CR 0.48 against IL's 0.27; README "Joint RL"). With D's clearance
    features (``disc_pairwise``) it no longer costs safety on the eval clips (CR 0.242
    against 0.224, EP@1.0 0.55 against 0.44, 3 seeds) but did on the validation share,
    which decides (safety CR 0.25 against 0.17 after 16 batches)."""
    ogo_targets: str = "all"
    """Which decisions OGO fine-tunes on: "all" of the buffer's (the executed plan as its own
    target where neither rule applies) or only the "retimed" ones."""
    gamma_safe_s: float = 2.0
    """γ_safe: a decision whose latched interval's min TTC is under this is compressed (s)."""
    rho_compress: float = 0.8
    """ρ < 1: travel over the horizon is scaled by this for safety-driven deceleration."""
    rho_extend: float = 1.15
    """ρ' > 1: travel scale for efficiency-driven acceleration."""
    lag_m: float = 2.0
    """A decision lags the expert when its progress trails the log by more than this (m)."""
    extend_efficiency_only: bool = False
    """Extend only decisions of efficiency clips (compression still applies to all)."""
    extend_ttc_s: float = 3.0
    """A lagging decision is extended only when its latched interval's min TTC is at
    least this (s; 3.0 = T_max: nothing in conflict within the TTC horizon)."""
    il_mix: bool = True
    """Mix the imitation loss on expert samples into OGO fine-tuning."""
    il_weight: float = 1.0
    """Weight of the imitation loss in the mix."""
    gen_lr: float = 5e-5
    """AdamW learning rate of the generator."""
    gen_minibatch: int = 32
    """Targets per generator step."""
    gen_steps: int = 16
    """Generator steps per turnover."""
    # -- evaluation ----------------------------------------------------------------------
    eval_every: int = 10
    """Evaluate every this many batches (and at the end)."""
    val_clips: int = 24
    """Validation clips per objective held out of the train subsets (model selection)."""
    eval_clips: int | None = None
    """Eval clips per objective (None: the whole eval subsets)."""
    baselines: bool = True
    """Also evaluate IL, the untrained discriminator, the supervised scorer and PDM."""
    scorer_clips: int = 256
    """Train clips rolled out (random candidate) to train the supervised (rule-based) scorer baseline."""
    scorer_steps: int = 1000
    """Optimiser steps of the supervised scorer (× ``scorer_batch`` decisions × M candidates).
    Measured on the validation share: 200 steps on 128 clips reached safety CR 0.31–0.42,
    1,000 on 256 clips 0.29 (IL 0.44); a weaker baseline would flatter RL."""
    scorer_lr: float = 3e-4
    """Learning rate of the supervised scorer (its own: ``disc_lr`` is sized for RL steps)."""
    scorer_batch: int = 32
    """Decisions per supervised-scorer step."""
    env_batch: int = 64
    """Environments simulated at once in evaluation."""
    # -- where it runs -----------------------------------------------------------------
    device: str = "cpu"
    """Where this process runs the networks: "cpu" or "cuda[:N]" (rollouts, updates and
    evaluations; Ray workers run their rollouts on CPU). See rad2cli.models.device."""
    backend: str = "local"
    """Where each batch's rollout collection runs: "local" (this process) or "ray" (Ray
    workers; the learner and the evaluations stay in the driver)."""
    ray_address: str | None = None
    """Ray cluster to join ("auto", "HOST:6379", "ray://HOST:10001"); None: a local instance."""
    workers: int | None = None
    """Ray workers, one CPU each (None: all the CPUs Ray offers)."""
    clips_per_task: int = 8
    """Clips per rollout task (all G rollouts of a clip in one task; tasks run one after
    another locally, in parallel on Ray). Results do not depend on the backend or the
    number of workers; they do, in the last digits, on this (torch's batched kernels
    round differently for other batch sizes)."""

    def __post_init__(self):
        def bad(msg, f):
            raise Rad2InputError(msg, field=f)

        if self.group_size < 2:
            bad("--group-size must be at least 2 (advantages are relative to a group)", "group_size")
        if self.candidates < self.group_size:
            bad(f"-M {self.candidates} must be at least the group size {self.group_size}", "candidates")
        if self.clips_per_batch < 1:
            bad("--clips-per-batch must be at least 1", "clips_per_batch")
        if self.batches is None and self.minutes is None:
            bad("give --batches or --minutes", "batches")
        if self.batches is not None and self.batches < 1:
            bad("--batches must be at least 1", "batches")
        if self.minutes is not None and not self.minutes > 0:
            bad("--minutes must be positive", "minutes")
        if self.ratio not in RATIOS:
            bad(f"--ratio must be one of {', '.join(RATIOS)}", "ratio")
        if self.disc_init not in DISC_INITS:
            bad(f"--disc-init must be one of {', '.join(DISC_INITS)}", "disc_init")
        if not 0 < self.clip_eps < 1:
            bad("--clip-eps must be in (0, 1)", "clip_eps")
        if not 0 < self.rho_compress < 1 or not self.rho_extend > 1:
            bad("need 0 < --rho-compress < 1 < --rho-extend", "rho_compress")
        if self.reward_mix not in ("sum", "objective"):
            bad("--reward-mix must be sum or objective", "reward_mix")
        if self.adv_scale not in ("std", "none"):
            bad("--adv-scale must be std or none", "adv_scale")
        if self.reward_ttc not in ("all", "front"):
            bad("--reward-ttc must be all or front", "reward_ttc")
        if self.ogo_targets not in ("all", "retimed"):
            bad("--ogo-targets must be all or retimed", "ogo_targets")
        if self.explore not in ("softmax", "softmax-z"):
            bad("--explore must be softmax or softmax-z", "explore")
        if not self.temperature > 0:
            bad("--temperature must be positive", "temperature")
        if self.segment_s is not None and not self.segment_s >= 0.5:
            bad("--segment-s must be at least 0.5 s", "segment_s")
        if self.credit_window_s is not None and not self.credit_window_s >= 0:
            bad("--credit-window must be at least 0 s", "credit_window_s")
        if not self.rule_mix >= 0:
            bad("--rule-mix must be at least 0", "rule_mix")
        if self.clips_per_task < 1:
            bad("--clips-per-task must be at least 1", "clips_per_task")
        from rad2cli.models.device import check_device_name
        from rad2cli.simulate import check_backend

        check_device_name(self.device)
        check_backend(self.backend, self.ray_address, self.workers)
        if self.buffer_batches < 1 or self.eval_every < 1:
            bad("--buffer-batches and --eval-every must be at least 1", "buffer_batches")
