"""``RLConfig``: every knob of ``rad2 rl`` as a documented field (after TRL's GRPOConfig).

A field is the whole knob: ``rad2 rl --set FIELD=VALUE``, the run's ``config.toml`` and
``rad2 rl --help`` follow from its name, type, default and docstring (``rad2cli.cli.rl``).
Values the paper leaves open were chosen from measurements on the embedded benchmark;
the measurements and the options measured no better are in ``docs/rl.md``.

The controls each switch exactly one term of the discriminator's loss: ``disc_rl`` the
TC-GRPO term, ``entropy`` the adaptive entropy bonus, ``rule_mix`` the supervised anchor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rad2cli.backends import Execution
from rad2cli.errors import Rad2InputError
from rad2cli.overrides import FLAT
from rad2cli.sim.defaults import AGENTS, H_REUSE

DISC_INITS = ("head", "random", "scorer")
RATIOS = ("selection", "score")
RULE_LABELS = ("log", "cv")
CREDITS = ("rollout", "interval", "to_go", "branch", "oracle", "oracle_gap")
BRANCH_OBJECTIVES = ("chosen", "group")
RATIO_REFS = ("behaviour", "proximal")
OFF_ROAD = ("ignore", "fail")


@dataclass(frozen=True)
class RLConfig:
    """Joint TC-GRPO + OGO settings."""

    # -- collection --------------------------------------------------------------
    group_size: int = 4
    """G: rollouts per clip from the same initial state (the advantage group)."""
    clips_per_batch: int = 16
    """C: clips per batch (balanced between safety and efficiency); B = C × G environments."""
    h_reuse: int = H_REUSE
    """Latched execution (steps of 0.1 s)."""
    candidates: int = 32
    """M candidates per decision."""
    sample_steps: int | None = None
    """Denoising steps K (None: the model's default)."""
    sampler: str | None = None
    """"ddim" or "truncated" (None: the one the generator was pretrained for; a generator
    samples only its own way, so this checks rather than chooses)."""
    agents: str = AGENTS
    """Other road users ("log" replay or reactive "idm")."""
    reward_mix: str = "objective"
    """The rollout reward: r_coll + r_eff on every clip ("sum", the paper) or by the clip's
    curated objective, r_coll on safety clips and r_eff on efficiency clips ("objective")."""
    explore: str = "softmax-z"
    """Exploration rule: "softmax-z" (p ∝ exp(z/τ), z = D's scores standardised over the
    M candidates: near-greedy however small the score gaps) or "softmax" (p ∝ exp(s/τ))."""
    temperature: float = 0.25
    """τ of the exploration rule (z units for softmax-z, score units for softmax)."""
    z_std_floor: float = 0.0
    """softmax-z: the spread of a decision's scores is taken as at least this (score units)
    in exploration and in the TC-GRPO ratio alike (``Selector.std_floor``). The selection
    ratio's gradient scales as 1/(τ·σ) in the spread σ, so an undecided D (σ → 0) takes the
    loudest PG steps; a floor bounds them and draws such decisions nearly uniformly (0: off)."""
    batches: int | None = 40
    """Stop after this many batches (None: only the ``minutes`` budget)."""
    minutes: float | None = None
    """Stop collecting after this many minutes (None: only ``batches``)."""
    buffer_batches: int = 8
    """FIFO buffer capacity (batches); the generator updates once per full turnover."""
    # -- TC-GRPO (discriminator) --------------------------------------------------
    disc_rl: bool = True
    """The TC-GRPO term in D's loss (False: that term alone is dropped; the entropy bonus and
    the anchor stay as set)."""
    disc_pairwise: bool = True
    """Give D candidate–agent clearance features (``ModelConfig.disc_pairwise``, a deviation
    from the paper's D; False: the paper's D)."""
    disc_encoder: str = "own"
    """D's scene tokens (``ModelConfig.disc_encoder``): "own" encoders (the paper's D) or
    "shared", the generator's, computed once per decision and read detached (G's encoder
    frozen for D; D's updates recompute them with the current G under no_grad)."""
    disc_init: str = "scorer"
    """"head": D's encoders start from the generator's; "random": from scratch; "scorer":
    from the supervised rule-based scorer baseline (a randomly initialised D, then
    ``scorer_steps`` supervised steps on rule labels of ``scorer_clips`` train clips)."""
    clip_eps: float = 0.2
    """ε of the clipped ratio."""
    dual_clip: float | None = None
    """c > 1 of dual clipping (Ye et al. 2020): for A < 0 the objective is bounded below by
    c·A, so a sample whose ratio ran far above 1 + ε stops pushing (None: plain PPO clip)."""
    pg_max_age: int | None = None
    """The TC-GRPO term uses only decisions collected at most this many batches ago (0: the
    newest batch only; None: the whole buffer). The anchor always uses the whole buffer."""
    ratio: str = "selection"
    """What the clipped ratio is taken of: "selection", the probability the exploration rule
    gave the chosen candidate among the decision's M (a ranking signal); "score", D's score
    of the chosen candidate alone (the paper's literal D_φ/D_φold; see rad2cli.rl.losses)."""
    filter: bool = True
    """Drop groups whose reward std is under ``filter_std`` (clip filtering)."""
    filter_std: float = 0.02
    """Reward std threshold of clip filtering (reward units)."""
    filter_rel: float | None = None
    """Clip filtering relative to each objective's reward scale instead: a group is dropped
    when its reward std is under this × the std of all rewards of its objective in the
    batch (None: the absolute ``filter_std``)."""
    credit: str = "rollout"
    """What each decision's advantage is computed from: "rollout", the rollout's reward on
    every decision (the paper's A_i); "interval", on safety clips the r_coll margin of the
    decision's own latched interval (steps t+1 .. t+h_reuse), standardised against the
    group's other rollouts over the same steps; "to_go", the r_coll bottleneck from the
    decision on (steps after t), likewise. Efficiency clips keep their rollout's r_eff
    (progress is only measured at the end). "oracle", a privileged diagnostic control,
    not a method: the rule teacher's z-score of the chosen candidate among the decision's
    M (``rad2cli.rl.credit.chosen_label_z``), whatever the rollout did; "oracle_gap", its
    label less the M's mean, unstandardised (a hit outweighs pace differences). "branch":
    counterfactual branches in the simulator, the chosen candidate's reward over
    ``branch_steps`` against K − 1 other candidates' from the same state
    (``rad2cli.rl.branch``; log-replay agents)."""
    branch_decisions: int = 256
    """With ``credit`` "branch": decisions of each batch branched (drawn from all of the
    batch's decisions, clip filtering aside); those whose branches differ are the ones
    buffered (``rad2cli.rl.branch``)."""
    branch_group: int = 8
    """With ``credit`` "branch": candidates K each branched decision is driven with, its
    chosen one and K − 1 others (2..candidates)."""
    branch_steps: int = 40
    """With ``credit`` "branch": simulation steps (0.1 s) each branch holds its candidate,
    at most the tracker's horizon (40)."""
    branch_objective: str = "chosen"
    """With ``credit`` "branch", which candidates TC-GRPO's clipped term trains: "chosen",
    the executed one with its advantage against the branches' mean (one sample of the
    policy gradient, as the paper's term); "group", all K branched candidates at once,
    each weighted by its behaviour probability (importance-corrected for the uniform draw
    of the others) against their probability-weighted mean: the expected gradient over
    the branched set (``rad2cli.rl.branch.group_masses``). Needs ``ratio`` "selection"."""
    ratio_ref: str = "behaviour"
    """With ``branch_objective`` "group", the policy the clipped ratio, the masses and the
    candidates' baseline are taken against: "behaviour", the selection probabilities the
    rollout drew with (up to ``buffer_batches`` − 1 batches old: the anchor moves D so far
    between batches that most old decisions sit outside the clip range and give no
    gradient); "proximal", D's own probabilities at the first step of each update that
    draws the decision (detached), so the trust region bounds how far one update moves a
    decision, not how far D has moved since collection (decoupled PPO, Hilton et al.
    2022). The group estimate needs no importance weight for this: its candidates were
    drawn uniformly, whatever the behaviour policy (``rad2cli.rl.branch.proximal_terms``)."""
    eff_collision_penalty: float = 0.0
    """With ``reward_mix`` "objective": subtracted from r_eff of an efficiency-clip rollout
    that collided (0: a collision there goes unpenalised, as before; with ``off_road``
    "fail", leaving the drivable area counts as colliding)."""
    off_road: str = "ignore"
    """Whether leaving the drivable area is a safety failure: "fail" counts an off-road step
    as a collision step in r_coll (T_t = 0), vetoes off-road candidates in the rule labels
    (the anchor's and the supervised scorer's, as the PDM planner does) and counts an
    off-road clip as unsafe in the validation score 2·Safety@1 + EP@1.0 that selects the
    checkpoint; "ignore": none of these see the road (the paper's reward and metrics)."""
    disc_lr: float = 1e-4
    """AdamW learning rate of the discriminator (1e-4 with the anchor; 3e-5 without it)."""
    rule_mix: float = 10.0
    """Weight of the supervised anchor in every discriminator step: binary cross-entropy of
    D's scores of all M candidates against their rule labels (``rad2cli.rl.scorer``) at the
    buffer's own decisions; 0: off (the paper)."""
    rule_labels: str | None = None
    """Where the rule labels (the anchor's and the supervised scorer's) get the other agents'
    futures: "log", their logged futures (a privileged teacher; log replay only); "cv", the
    agents D observes at the decision extrapolated at constant velocity (what the planner
    can know). None: "log" with ``agents`` "log", "cv" with "idm"."""
    disc_minibatch: int = 64
    """Decisions per discriminator step (all M candidates of each are scored)."""
    disc_steps: int = 12
    """Discriminator steps per batch, each on a fresh balanced sample of the whole buffer."""
    grad_terms_every: int = 4
    """Measure each loss term's gradient norm (before the shared clip) on every this many-th
    discriminator step, at one extra backward pass per term there (0: never)."""
    entropy: bool = True
    """Adaptive entropy bonus β = exp(λ)·1[H̄ < target] on D's scores. Under "softmax-z"
    exploration it does not widen exploration (the rule is scale-free); it keeps D's
    scores away from 0 and 1, where the sigmoid's gradient vanishes."""
    entropy_target: float = 0.45
    """Target mean Bernoulli entropy of the scores (nats; max ln 2 ≈ 0.693)."""
    entropy_lambda0: float = -2.0
    """Initial λ."""
    entropy_lr: float = 0.5
    """Learning rate of λ."""
    entropy_beta_max: float = 0.5
    """Upper bound of β = exp(λ) (λ stops rising at ln of this)."""

    @property
    def selector(self):
        """The exploring selection rule of collection (rad2cli.sim.selection.Selector)."""
        from rad2cli.sim.selection import Selector

        return Selector(self.explore, self.temperature, self.z_std_floor)

    @property
    def labels(self) -> str:
        """The rule-label source in force (``rule_labels`` resolved)."""
        return self.rule_labels or ("cv" if self.agents == "idm" else "log")

    # -- OGO (generator) --------------------------------------------------------------
    ogo: bool = False
    """Fine-tune the generator on retimed targets once per buffer turnover (off by default:
    measured less safe on the validation share, docs/rl.md)."""
    gamma_safe_s: float = 2.0
    """γ_safe: a decision whose latched interval (the steps its controls drive to) has a
    front TTC under this is compressed (s). The front TTC counts only agents not behind
    the ego's rear axle (a follower closing in is no reason to brake)."""
    rho_compress: float = 0.8
    """ρ < 1: travel over the horizon is scaled by this for safety-driven deceleration."""
    rho_extend: float = 1.15
    """ρ' > 1: travel scale for efficiency-driven acceleration."""
    lag_m: float = 2.0
    """A decision lags the expert when its progress trails the log by more than this (m)."""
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
    """Train clips rolled out (random candidate) to train the supervised scorer."""
    scorer_steps: int = 1000
    """Optimiser steps of the supervised scorer (× ``scorer_batch`` decisions × M candidates)."""
    scorer_lr: float = 3e-4
    """Learning rate of the supervised scorer (its own: ``disc_lr`` is sized for RL steps)."""
    scorer_batch: int = 32
    """Decisions per supervised-scorer step."""
    env_batch: int = 64
    """Environments simulated at once in evaluation."""
    # -- where it runs -----------------------------------------------------------------
    execution: Execution = field(default_factory=Execution, metadata={FLAT: True})
    """Where it runs: each batch's rollout collection (the learner and the evaluations stay in the driver) and the networks (:class:`~rad2cli.backends.Execution`; its keys also flat:
    ``backend``, ``ray_address``, ``workers``, ``device``)."""
    clips_per_task: int = 8
    """Clips per rollout task (all G rollouts of a clip in one task). Results do not depend
    on the backend or the number of workers; they do, in the last digits, on this (torch's
    batched kernels round differently for other batch sizes)."""

    def _check_branch(self, bad) -> None:
        """The ``credit`` "branch" settings (``bad(message, field)`` raises)."""
        if self.branch_objective != "chosen" and self.credit != "branch":
            bad("branch_objective applies to credit=branch only", "branch_objective")
        if self.ratio_ref not in RATIO_REFS:
            bad(f"ratio_ref must be one of {', '.join(RATIO_REFS)}", "ratio_ref")
        if self.ratio_ref == "proximal" and self.branch_objective != "group":
            bad("ratio_ref=proximal needs branch_objective=group (the chosen candidate alone would need an "
                "importance weight for the behaviour policy)", "ratio_ref")
        if self.credit != "branch":
            return
        if self.agents != "log":
            bad("credit=branch replays the logged agents from each decision; with --agents idm their state "
                "there is not recorded (use --agents log)", "credit")
        if not 2 <= self.branch_group <= self.candidates:
            bad(f"branch_group must be in 2..candidates ({self.candidates})", "branch_group")
        if self.branch_decisions < 1:
            bad("branch_decisions must be at least 1", "branch_decisions")
        if self.branch_objective not in BRANCH_OBJECTIVES:
            bad(f"branch_objective must be one of {', '.join(BRANCH_OBJECTIVES)}", "branch_objective")
        if self.branch_objective == "group" and self.ratio != "selection":
            bad("branch_objective=group trains each candidate's selection probability (use ratio=selection)",
                "branch_objective")
        from rad2cli.sim.ilqr import ILQRConfig

        H = ILQRConfig().horizon_steps
        if not 1 <= self.branch_steps <= H:
            bad(f"branch_steps must be in 1..{H} (the tracker's horizon)", "branch_steps")

    def __post_init__(self):
        def bad(msg, f):
            raise Rad2InputError(msg, field=f)

        if self.group_size < 2:
            bad("group_size (--group-size) must be at least 2 (advantages are relative to a group)", "group_size")
        if self.candidates < self.group_size:
            bad(f"candidates (-M) {self.candidates} must be at least the group size {self.group_size}", "candidates")
        if self.clips_per_batch < 1:
            bad("clips_per_batch must be at least 1", "clips_per_batch")
        if self.batches is None and self.minutes is None:
            bad("give --batches or --minutes", "batches")
        if self.batches is not None and self.batches < 1:
            bad("batches (--batches) must be at least 1", "batches")
        if self.minutes is not None and not self.minutes > 0:
            bad("minutes (--minutes) must be positive", "minutes")
        if self.ratio not in RATIOS:
            bad(f"ratio must be one of {', '.join(RATIOS)}", "ratio")
        if self.disc_encoder not in ("own", "shared"):
            bad("disc_encoder must be own or shared", "disc_encoder")
        if self.disc_init not in DISC_INITS:
            bad(f"disc_init must be one of {', '.join(DISC_INITS)}", "disc_init")
        if not 0 < self.clip_eps < 1:
            bad("clip_eps must be in (0, 1)", "clip_eps")
        if self.dual_clip is not None and not self.dual_clip > 1:
            bad("dual_clip must be above 1 (or none)", "dual_clip")
        if self.pg_max_age is not None and self.pg_max_age < 0:
            bad("pg_max_age must be at least 0 (or none)", "pg_max_age")
        if not 0 < self.rho_compress < 1:
            bad("need 0 < rho_compress < 1 < rho_extend", "rho_compress")
        if not self.rho_extend > 1:
            bad("need 0 < rho_compress < 1 < rho_extend", "rho_extend")
        if self.reward_mix not in ("sum", "objective"):
            bad("reward_mix must be sum or objective", "reward_mix")
        if self.explore not in ("softmax", "softmax-z"):
            bad("explore must be softmax or softmax-z", "explore")
        if not self.temperature > 0:
            bad("temperature must be positive", "temperature")
        if not self.z_std_floor >= 0:
            bad("z_std_floor must be at least 0", "z_std_floor")
        if self.filter_rel is not None and not self.filter_rel >= 0:
            bad("filter_rel must be at least 0 (or none)", "filter_rel")
        if self.credit not in CREDITS:
            bad(f"credit must be one of {', '.join(CREDITS)}", "credit")
        self._check_branch(bad)
        if self.off_road not in OFF_ROAD:
            bad(f"off_road must be one of {', '.join(OFF_ROAD)}", "off_road")
        if not self.eff_collision_penalty >= 0:
            bad("eff_collision_penalty must be at least 0", "eff_collision_penalty")
        if not self.rule_mix >= 0:
            bad("rule_mix must be at least 0", "rule_mix")
        if self.rule_labels is not None and self.rule_labels not in RULE_LABELS:
            bad(f"rule_labels must be one of {', '.join(RULE_LABELS)}", "rule_labels")
        if self.rule_labels == "log" and self.agents == "idm":
            bad("rule_labels=log with --agents idm: the logged agent futures are not what reactive agents do "
                "(use rule_labels=cv)", "rule_labels")
        if not self.entropy_beta_max > 0:
            bad("entropy_beta_max must be positive", "entropy_beta_max")
        if self.grad_terms_every < 0:
            bad("grad_terms_every must be at least 0", "grad_terms_every")
        if self.clips_per_task < 1:
            bad("clips_per_task must be at least 1", "clips_per_task")
        if self.buffer_batches < 1:
            bad("buffer_batches must be at least 1", "buffer_batches")
        if self.eval_every < 1:
            bad("eval_every must be at least 1", "eval_every")
