"""Diffusion generator G_θ (paper Sec. 3.1.1): scene encoder + DiT denoiser + DDIM.

Design (why it is fast):
- Each candidate trajectory is ONE token: the whole (Tp, 2) trajectory is embedded by an
  MLP. Candidates never attend to each other (the paper's M modes are independent), so
  M can change at inference without retraining and candidate m's sample depends only on
  its own noise.
- A DiT block is adaLN-Zero-modulated (timestep + pooled scene) cross-attention from
  the candidate tokens to E_scene, then an adaLN MLP. E_scene and every block's K/V
  projections are computed once per scene and reused by all M candidates and K steps.

Parameterisation: the network predicts x0 (the clean normalised residual) — x0 (not ε)
prediction stays accurate at the few-step end of DDIM (K = 1 is a single x0 guess from
pure noise). The residual is ``(traj - cv) / scale(t)``, ``cv`` = ego speed × t along
+x (see :class:`ModelConfig` for the scale constants). Schedule: cosine ᾱ over T =
``train_steps`` discrete steps with ᾱ(T-1) ≈ 0, so DDIM sampling starts from pure noise.

Samplers (``ModelConfig.sampler``, fixed at pretraining):
- ``ddim`` (default, the paper's): training draws t ~ U{0..T-1} and z_t = √ᾱ z0 +
  √(1-ᾱ) ε; sampling runs K DDIM (η = 0) steps from ε at t = T-1.
- ``truncated`` (after DiffusionDrive): N_a anchors a_k (rad2cli.models.anchors) are
  fitted at pretraining. Training takes the anchor nearest the expert's z0 (masked
  squared distance), t ~ U{0..t_trunc} and z_t = √ᾱ a* + √(1-ᾱ) ε, and regresses x0̂ on
  z0: the denoiser learns to move a noisy anchor onto the scene's expert future.
  An anchor classifier on the pooled scene learns p(a* | scene) (cross-entropy).
  Sampling spreads the M candidates over the anchors (by that prior, or uniformly:
  :func:`~rad2cli.models.anchors.anchor_index`), starts each from √ᾱ a + √(1-ᾱ) ε at
  t_trunc and runs K ≤ 2 DDIM steps over :func:`truncated_timesteps`. A model trained
  one way refuses to sample the other.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from rad2cli.errors import Rad2InputError
from rad2cli.models import anchors as anchoring
from rad2cli.models.device import to_device
from rad2cli.models.encoders import (ANCHOR_DRAWS, SAMPLERS, ModelConfig, MultiheadCrossAttention, SceneEncoder,
                                     check_observation, mlp)
from rad2cli.models.linear import Linear
from rad2cli.sim.types import BEVConfig, Observation, ObsConfig, PlanConfig

MAX_CANDIDATES = 1024


def cosine_alpha_bar(steps: int, s: float = 0.008) -> torch.Tensor:
    """ᾱ_t for t = 0..steps-1 (Nichol & Dhariwal cosine schedule), float64, ᾱ_{T-1} ≈ 0."""
    t = torch.arange(1, steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return (f / math.cos(s / (1 + s) * math.pi / 2) ** 2).clamp(0.0, 1.0)


def ddim_timesteps(train_steps: int, k: int) -> list[int]:
    """K decreasing timesteps with 'trailing' spacing: starts at T-1, ends at T/K - 1."""
    return [int(round((i + 1) * train_steps / k)) - 1 for i in reversed(range(k))]


def truncated_timesteps(trunc_step: int, k: int) -> list[int]:
    """K decreasing timesteps of the truncated schedule, trailing spacing over
    0..trunc_step: starts at trunc_step, ends at (trunc_step+1)/K - 1."""
    return [int(round((i + 1) * (trunc_step + 1) / k)) - 1 for i in reversed(range(k))]


def timestep_embedding(t: torch.Tensor, dim: int, train_steps: int) -> torch.Tensor:
    """Sinusoidal embedding of integer diffusion times t (...,) → (..., dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    arg = (t.float() * (1000.0 / train_steps))[..., None] * freqs
    return torch.cat([arg.cos(), arg.sin()], -1)


class DiTBlock(nn.Module):
    """adaLN-Zero block on candidate tokens: x += g1·CrossAttn(mod(LN x), E_scene);
    x += g2·MLP(mod(LN x)). cond (B, 1 or M, d) broadcasts over candidates."""

    def __init__(self, d: int, heads: int, mlp_ratio: int, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.attn = MultiheadCrossAttention(d, heads, dropout)
        self.mlp = mlp(d, mlp_ratio * d, d, dropout)
        self.ada = Linear(d, 6 * d)
        nn.init.zeros_(self.ada.weight)  # adaLN-Zero: every block starts as the identity
        nn.init.zeros_(self.ada.bias)

    def forward(self, x, cond, kv, key_mask):
        sh1, sc1, g1, sh2, sc2, g2 = self.ada(F.silu(cond)).chunk(6, -1)
        x = x + g1 * self.attn.attend(self.norm1(x) * (1 + sc1) + sh1, kv, key_mask)
        return x + g2 * self.mlp(self.norm2(x) * (1 + sc2) + sh2)


class SceneContext:
    """What the denoiser needs from a scene, computed once: tokens, mask, pooled
    conditioning vector and every block's cached K/V."""

    def __init__(self, tokens, mask, pooled, kvs):
        self.tokens, self.mask, self.pooled, self.kvs = tokens, mask, pooled, kvs


class Generator(nn.Module):
    """G_θ(τ | o): M candidate trajectories (B, M, Tp, 2) ego frame per observation."""

    architecture = "rad2.generator.dit-token.v1"

    def __init__(
        self,
        cfg: ModelConfig = ModelConfig(),
        plan: PlanConfig = PlanConfig(),
        obs: ObsConfig = ObsConfig(),
        bev: BEVConfig = BEVConfig(),
    ):
        super().__init__()
        self.cfg, self.plan_cfg, self.obs_cfg, self.bev_cfg = cfg, plan, obs, bev
        d, tp = cfg.d_model, plan.num_waypoints
        self.num_waypoints = tp
        self.encoder = SceneEncoder(cfg, obs, bev)
        self.pool = Linear(d, d)
        self.t_mlp = mlp(d, d, d)
        self.in_mlp = mlp(tp * 2, d, d)
        self.blocks = nn.ModuleList(DiTBlock(d, cfg.num_heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.dit_layers))
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False)
        self.final_ada = Linear(d, 2 * d)
        self.out = Linear(d, tp * 2)
        for lin in (self.final_ada, self.out):  # start by predicting x0 = 0, i.e. constant velocity
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

        t = (torch.arange(1, tp + 1, dtype=torch.float32) * plan.waypoint_dt_s)
        self.register_buffer("t_s", t, persistent=False)  # (Tp,) waypoint times (s)
        scale = torch.stack([cfg.res_scale_floor_m + cfg.res_scale_x_m_s2 * t**2,
                             cfg.res_scale_floor_m + cfg.res_scale_y_m_s2 * t**2], -1)
        self.register_buffer("res_scale", scale, persistent=False)  # (Tp, 2) metres
        self.register_buffer("alpha_bar", cosine_alpha_bar(cfg.train_steps).float(), persistent=False)
        if cfg.sampler == "truncated":  # anchors (N_a, Tp, 2) normalised residuals: fitted by pretraining, saved
            self.register_buffer("anchors", torch.zeros(cfg.num_anchors, tp, 2))
            self.anchor_head = mlp(d, d, cfg.num_anchors)  # p(anchor | scene) from the pooled scene; built last,
            nn.init.zeros_(self.anchor_head[-1].weight)  # so the other weights match a DDIM model's for a seed;
            nn.init.zeros_(self.anchor_head[-1].bias)  # starts uniform

    # ------------------------------------------------------------------ normalisation

    def cv_extrapolation(self, ego: torch.Tensor) -> torch.Tensor:
        """Constant-velocity prior (B, Tp, 2): x = speed · t, y = 0."""
        x = ego[:, 0:1] * self.t_s
        return torch.stack([x, torch.zeros_like(x)], -1)

    def normalise(self, traj: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """traj (B, M, Tp, 2) metres → normalised residual (B, M, Tp, 2)."""
        return (traj - self.cv_extrapolation(ego)[:, None]) / self.res_scale

    def denormalise(self, z: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        return z * self.res_scale + self.cv_extrapolation(ego)[:, None]

    # ------------------------------------------------------------------ network

    def encode_scene(self, obs: Observation) -> tuple[torch.Tensor, torch.Tensor]:
        """E_scene (B, S_tok, d) and its mask (B, S_tok) bool."""
        check_observation(obs, self.obs_cfg, self.bev_cfg)
        return self.encoder(obs)

    def scene_context(self, obs: Observation) -> SceneContext:
        """The scene encoded for the denoiser (:class:`SceneContext`); ``obs`` on the model's device."""
        tokens, mask = self.encode_scene(obs)
        m = mask[..., None].to(tokens.dtype)
        pooled = self.pool((tokens * m).sum(1) / m.sum(1))  # (B, d)
        kvs = [blk.attn.kv(tokens) for blk in self.blocks]
        return SceneContext(tokens, mask, pooled, kvs)

    def predict_x0(self, ctx: SceneContext, z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Denoiser: noisy normalised residuals z_t (B, M, Tp, 2) at integer times t
        (B, M) or (B, 1) → predicted clean residuals (B, M, Tp, 2)."""
        B, M, tp, _ = z_t.shape
        cond = ctx.pooled[:, None, :] + self.t_mlp(timestep_embedding(t, self.cfg.d_model, self.cfg.train_steps))
        x = self.in_mlp(z_t.reshape(B, M, tp * 2))
        for blk, kv in zip(self.blocks, ctx.kvs):
            x = blk(x, cond, kv, ctx.mask)
        sh, sc = self.final_ada(F.silu(cond)).chunk(2, -1)
        return self.out(self.final_norm(x) * (1 + sc) + sh).view(B, M, tp, 2)

    # ------------------------------------------------------------------ training

    def loss(
        self,
        obs: Observation,
        target: torch.Tensor,
        target_mask: torch.Tensor | None = None,
        weight: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Imitation (denoising) loss.

        target (B, Tp, 2) ego-frame expert waypoints, target_mask (B, Tp) bool (True =
        supervise), weight (B,) optional per-scene weights. For each scene,
        ``il_draws_per_scene`` diffusion times and noises ε are drawn; ddim: t ~
        U{0..T-1}, z_t = √ᾱ z0 + √(1-ᾱ) ε; truncated: t ~ U{0..t_trunc}, z_t = √ᾱ a* +
        √(1-ᾱ) ε with a* the anchor nearest z0 (:meth:`nearest_anchor`). Either way
        loss = masked MSE(x0̂, z0) in normalised units; truncated adds
        ``anchor_cls_weight`` × the cross-entropy of :meth:`anchor_logits` against a*.
        Returns (scalar loss, logs: loss, mse_m (masked MSE in metres² of the x0 guess)).
        """
        B, tp = target.shape[0], self.num_waypoints
        if target.shape != (B, tp, 2):
            raise ValueError(f"target shape {tuple(target.shape)} is not (B, {tp}, 2)")
        home = obs.bev.device  # inputs moved to the model's device, the loss back to the caller's
        obs, target, target_mask, weight = to_device(self.alpha_bar.device, obs, target, target_mask, weight)
        if target_mask is None:
            target_mask = torch.ones(B, tp, dtype=torch.bool, device=target.device)
        n = self.cfg.il_draws_per_scene
        ctx = self.scene_context(obs)
        z0 = self.normalise(target[:, None], obs.ego) * target_mask[:, None, :, None]  # unsupervised points → CV
        z0 = z0.expand(B, n, tp, 2)
        dev = target.device
        truncated = self.cfg.sampler == "truncated"
        t_end = self.cfg.trunc_step + 1 if truncated else self.cfg.train_steps
        t = torch.randint(0, t_end, (B, n), generator=generator, device=generator.device if generator else dev).to(dev)
        eps = torch.randn(z0.shape, generator=generator, device=generator.device if generator else dev).to(dev)
        ab = self.alpha_bar[t][..., None, None]
        pos = self.nearest_anchor(z0[:, 0], target_mask) if truncated else None
        start = self.anchors[pos][:, None] if truncated else z0
        z_t = ab.sqrt() * start + (1 - ab).sqrt() * eps
        x0 = self.predict_x0(ctx, z_t, t)
        m = target_mask[:, None, :, None].to(x0.dtype).expand_as(x0)
        per_scene = ((x0 - z0) ** 2 * m).sum((1, 2, 3)) / m.sum((1, 2, 3)).clamp_min(1.0)
        logs = {}
        if truncated:  # DiffusionDrive's anchor classifier: which anchor the expert is nearest
            ce = F.cross_entropy(self.anchor_logits(ctx), pos, reduction="none")
            per_scene = per_scene + self.cfg.anchor_cls_weight * ce
            logs["anchor_ce"] = float(ce.detach().mean())
        w = torch.ones_like(per_scene) if weight is None else weight.to(per_scene.dtype)
        loss = (per_scene * w).sum() / w.sum().clamp_min(1e-8)
        with torch.no_grad():
            err_m = ((x0 - z0) * self.res_scale) ** 2
            mse_m = float((err_m * m).sum() / m.sum().clamp_min(1.0) * 2)  # per waypoint, x²+y²
        return loss.to(home), {"loss": float(loss.detach()), "mse_m2": mse_m, **logs}

    def anchor_logits(self, ctx: SceneContext) -> torch.Tensor:
        """(B, N_a) logits of p(anchor | scene) (truncated sampler only)."""
        return self.anchor_head(ctx.pooled)

    def nearest_anchor(self, z0: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B,) index of the anchor closest to normalised residuals z0 (B, Tp, 2) in squared
        distance over the supervised waypoints mask (B, Tp) (the DiffusionDrive positive)."""
        d2 = ((z0[:, None] - self.anchors[None]) ** 2 * mask[:, None, :, None].to(z0.dtype)).sum((2, 3))
        return d2.argmin(1)

    def finetune_loss(
        self,
        obs: Observation,
        target: torch.Tensor,
        target_mask: torch.Tensor | None = None,
        weight: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """OGO fine-tuning loss L_op toward optimised trajectories τ_opt (B, Tp, 2).

        Choice: the same x0-prediction denoising MSE as :meth:`loss`, toward the new
        targets. In x0-parameterisation this is exactly an MSE between the generator's
        one-shot denoised trajectory x0̂ (from noisy versions of τ_opt) and τ_opt, summed
        over the horizon — the paper's L_op — while keeping the model a proper diffusion
        model (back-propagating through a full K-step sample would collapse modes and
        cost K× more). Mix with :meth:`loss` on expert data as the paper suggests.
        """
        return self.loss(obs, target, target_mask, weight, generator)

    # ------------------------------------------------------------------ sampling

    def resolve_sampler(self, sampler: str | None = None) -> str:
        """The sampler to use (None: the one the model was pretrained for); a model refuses
        the other one, naming its checkpoint when it was loaded from one."""
        name = self.cfg.sampler if sampler is None else sampler
        where = {"file": getattr(self, "checkpoint_path", None), "field": "sampler"}
        if name not in SAMPLERS:
            raise Rad2InputError(f"sampler {name!r} must be one of {', '.join(SAMPLERS)}", **where)
        if name == "truncated" and self.cfg.sampler != "truncated":
            raise Rad2InputError("the generator was pretrained without anchors; the truncated sampler needs one "
                                 "pretrained with --sampler truncated", **where)
        if name == "ddim" and self.cfg.sampler != "ddim":
            raise Rad2InputError(f"the generator was pretrained for the truncated sampler (t ≤ {self.cfg.trunc_step} "
                                 "around anchors); DDIM from pure noise needs one pretrained with --sampler ddim",
                                 **where)
        return name

    def check_sampling_args(self, num_candidates: int, num_steps: int | None, sampler: str | None = None) -> int:
        """Validate M, K and the sampler; returns K (the sampler's default when None)."""
        if not isinstance(num_candidates, int) or not 1 <= num_candidates <= MAX_CANDIDATES:
            raise Rad2InputError(f"num_candidates={num_candidates} must be in 1..{MAX_CANDIDATES}", field="num_candidates")
        truncated = self.resolve_sampler(sampler) == "truncated"
        k = (self.cfg.trunc_sample_steps if truncated else self.cfg.sample_steps) if num_steps is None else num_steps
        k_max = self.cfg.trunc_step + 1 if truncated else self.cfg.train_steps
        if not isinstance(k, int) or not 1 <= k <= k_max:
            raise Rad2InputError(f"num_steps={k} must be in 1..{k_max}" + (" (trunc_step + 1)" if truncated else ""),
                                 field="num_steps")
        return k

    def initial_noise(self, batch: int, num_candidates: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """ε (B, M, Tp, 2). Drawn one candidate at a time, so candidate m's noise depends
        only on the seed, B and m — not on M (makes candidate independence testable and
        lets callers grow M reproducibly)."""
        dev = generator.device if generator is not None else self.alpha_bar.device
        draws = [torch.randn(batch, self.num_waypoints, 2, generator=generator, device=dev) for _ in range(num_candidates)]
        return torch.stack(draws, 1).to(self.alpha_bar.device)

    def sample(
        self,
        obs: Observation,
        num_candidates: int | None = None,
        num_steps: int | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        sampler: str | None = None,
        anchor_keys: torch.Tensor | None = None,
        anchor_draw: str | None = None,
        context: SceneContext | None = None,
    ) -> torch.Tensor:
        """M candidates per scene → (B, M, Tp, 2) ego frame (m), by DDIM (η = 0) from pure
        noise or by the truncated sampler from anchors (module docstring); ``sampler``
        None: the one the model was pretrained for, K None: that sampler's default.

        Deterministic given ``generator``'s seed (or explicit ``noise`` (B, M, Tp, 2),
        which then fixes M; truncated also draws the anchor keys (B, N_a) from
        ``generator`` after the noise unless ``anchor_keys`` gives them; ``anchor_draw``
        None: the config's, :func:`~rad2cli.models.anchors.anchor_index`). The
        scene is encoded once and shared by the M candidates and the K steps (``context``:
        already encoded by :meth:`scene_context` of these observations, e.g. to hand the
        same tokens to a shared-encoder discriminator). Gradients
        flow if called outside no_grad/inference_mode. Runs on the model's device; the
        candidates come back on the observation's.
        """
        if noise is not None:
            num_candidates = int(noise.shape[1])
        m = self.cfg.num_candidates if num_candidates is None else num_candidates
        sampler = self.resolve_sampler(sampler)
        k = self.check_sampling_args(m, num_steps, sampler)
        home = obs.bev.device
        obs, noise, anchor_keys = to_device(self.alpha_bar.device, obs, noise, anchor_keys)
        ctx = self.scene_context(obs) if context is None else context
        B = obs.batch_size
        if noise is None:
            noise = self.initial_noise(B, m, generator)
        elif noise.shape[0] != B or noise.shape[2:] != (self.num_waypoints, 2):
            raise ValueError(f"noise shape {tuple(noise.shape)} is not (B, M, {self.num_waypoints}, 2)")
        z = noise.to(ctx.tokens.dtype)
        if sampler == "ddim":
            steps = ddim_timesteps(self.cfg.train_steps, k)
        else:
            steps = truncated_timesteps(self.cfg.trunc_step, k)
            n = self.cfg.num_anchors
            if anchor_keys is None:
                anchor_keys = anchoring.anchor_keys(B, n, generator).to(z.device)
            elif tuple(anchor_keys.shape) != (B, n):
                raise ValueError(f"anchor_keys shape {tuple(anchor_keys.shape)} is not (B, N_a) = ({B}, {n})")
            draw = self.cfg.anchor_draw if anchor_draw is None else anchor_draw
            if draw not in ANCHOR_DRAWS:
                raise Rad2InputError(f"anchor_draw {draw!r} must be one of {', '.join(ANCHOR_DRAWS)}",
                                     field="anchor_draw")
            probs = self.anchor_logits(ctx).softmax(-1) if draw == "learned" else None
            idx = anchoring.anchor_index(anchor_keys, m, probs)
            ab = self.alpha_bar[steps[0]]
            z = ab.sqrt() * self.anchors[idx] + (1 - ab).sqrt() * z
        return self.denormalise(self.denoise(ctx, z, steps), obs.ego).to(home)

    def denoise(self, ctx: SceneContext, z: torch.Tensor, steps: list[int]) -> torch.Tensor:
        """DDIM (η = 0) from z (B, M, Tp, 2) at time steps[0] down the decreasing ``steps``;
        returns the last x0 guess (B, M, Tp, 2), clamped to ±x0_clip."""
        B, clip = z.shape[0], self.cfg.x0_clip
        for i, t in enumerate(steps):
            tt = torch.full((B, 1), t, dtype=torch.long, device=z.device)
            x0 = self.predict_x0(ctx, z, tt).clamp(-clip, clip)
            if i == len(steps) - 1:
                return x0
            ab, ab_next = self.alpha_bar[t], self.alpha_bar[steps[i + 1]]
            eps = (z - ab.sqrt() * x0) / (1 - ab).sqrt()
            z = ab_next.sqrt() * x0 + (1 - ab_next).sqrt() * eps
        return z
