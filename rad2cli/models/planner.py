"""The generator (optionally reranked by a discriminator) as a closed-loop planner."""

from __future__ import annotations

import numpy as np
import torch

from rad2cli.models.device import to_device


class GeneratorPlanner:
    """M candidates from G_θ per decision (K = ``num_steps`` steps of ``sampler``: "ddim",
    "truncated", or None for the one the generator was pretrained for); scores from D_φ
    when given, else uniform. A shared-encoder D scores from the scene tokens G encoded
    for the decision, so the scene is encoded once (rad2cli.models.discriminator).

    With uniform scores the rollout picks a candidate at random (``select="random"``),
    the imitation baseline of the paper's tables.
    """

    needs_observation = True

    def __init__(self, generator, num_candidates: int = 32, num_steps: int | None = None, seed: int = 0,
                 discriminator=None, name: str | None = None, sampler: str | None = None):
        generator.check_sampling_args(num_candidates, num_steps, sampler)
        if getattr(discriminator, "shared", False):
            discriminator.check_encoder(generator)
        self.gen = generator.eval()
        self.disc = discriminator.eval() if discriminator is not None else None
        self.M, self.K = num_candidates, num_steps
        self.sampler = generator.resolve_sampler(sampler)
        self.g = torch.Generator().manual_seed(seed)
        self.name = name or ("generator+discriminator" if discriminator is not None else "generator")

    def noise(self, rngs, batch: int) -> torch.Tensor | None:
        """Initial noise (P, M, Tp, 2) for the P planned environments, each from its own
        generator in ``rngs`` (P,) (None: draw from the planner's seed, which makes results
        depend on batching)."""
        if rngs is None:
            return None
        tp = self.gen.num_waypoints
        return torch.from_numpy(np.stack([r.standard_normal((self.M, tp, 2)) for r in rngs]).astype(np.float32))

    def anchor_keys(self, rngs) -> torch.Tensor | None:
        """Anchor keys (P, N_a) uniform for the truncated sampler, each environment's from its
        own generator after its noise (rad2cli.models.anchors); None for DDIM or without rngs."""
        if rngs is None or self.sampler != "truncated":
            return None
        n = self.gen.cfg.num_anchors
        return torch.from_numpy(np.stack([r.random(n) for r in rngs]).astype(np.float32))

    @torch.inference_mode()
    def plan(self, obs, env, idx, rngs=None):
        noise = self.noise(rngs, len(idx))
        args = dict(generator=self.g, noise=noise, sampler=self.sampler, anchor_keys=self.anchor_keys(rngs))
        if getattr(self.disc, "shared", False):  # one scene encoding for G and D
            (o,) = to_device(self.gen.alpha_bar.device, obs)
            ctx = self.gen.scene_context(o)
            cand = self.gen.sample(o, self.M, self.K, context=ctx, **args)
            scores = self.disc(o, cand, tokens=(ctx.tokens, ctx.mask)).cpu().numpy()
            cand = cand.cpu()
        else:
            cand = self.gen.sample(obs, self.M, self.K, **args)
            scores = self.disc(obs, cand).numpy() if self.disc is not None else np.zeros(cand.shape[:2])
        return cand.numpy().astype(np.float64), scores
