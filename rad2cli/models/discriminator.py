"""RL discriminator D_φ (paper Sec. 3.1.2): scores candidate trajectories in [0, 1].

- Trajectory encoding: a shared per-point MLP embeds each waypoint (position, its Fourier
  features — the same basis as the BEV patch centres — and its time), a learnable [cls] token is prepended and a small transformer encoder runs over
  the Tp + 1 tokens; the [cls] output is the query Q_τ. Deviation: the ego state
  embedding is added to [cls], so D can judge a candidate against the current speed.
- Scene (``ModelConfig.disc_encoder``):
  - "own" (default, the paper's D): own map and agent encoders E*_m, E*_a (same classes
    as the generator's, separate weights) and its own BEV CNN for T_b (the paper shares
    the perception BEV; here the BEV CNN plays that role).
    :meth:`Discriminator.init_from_generator` copies all three from a generator.
  - "shared" (deviation, issue 31): no scene encoders. D reads the generator's fused
    scene tokens E_scene (:meth:`Generator.encode_scene`, ordered [bev | map | agent |
    route | ego]), split into its BEV, map and agent sets, so a decision encodes its
    scene once for G and D. The tokens are read detached: G's encoder is frozen for D
    (D's loss never trains G; G changes only by its own losses, e.g. OGO, and D then reads
    the changed tokens). The planner hands D the tokens G computed for the decision;
    training paths :meth:`~Discriminator.attach_encoder` the generator and D recomputes
    them under no_grad. The ego embedding stays D's own (an MLP of 3 numbers).
- Interaction: Ψ = cross-attention block (residual, pre-norm, MLP).
  O_m = Ψ(Q_τ, T*_m), O_b = Ψ(Q_τ, T_b), O_a = Ψ(Q_τ, T*_a), T_a∩m = Ψ(T*_a, T*_m),
  O_a∩m = Ψ(Q_τ, T_a∩m); score = σ(MLP([O_m; O_b; O_a; O_a∩m])).
- Pairwise clearance (``ModelConfig.disc_pairwise``, deviation): for every candidate and
  every agent observed now, the candidate's waypoints relative to the agent's
  constant-velocity forecast at the same times (offsets and distances, plus the agent's
  size) go through an MLP and are max-pooled over the agents into Q_τ. Cross-attention
  from one [cls] token must otherwise discover from scratch that a waypoint and an
  agent meeting at the same time is what matters (measured: see ``RLConfig.disc_pairwise``).
- Every key set gets one learned always-valid "null" token, so a scene without map
  elements or agents still attends to something (no NaN from an all-masked row).

The scene is encoded once per scene and shared by its M candidates; each candidate's
score depends only on that candidate (queries are independent in cross-attention).
"""

from __future__ import annotations

import torch
from torch import nn

from rad2cli.errors import Rad2InputError
from rad2cli.models.device import to_device
from rad2cli.models.encoders import (
    NUM_FOURIER,
    POS_SCALE_M,
    SIZE_SCALE_M,
    AgentEncoder,
    BEVEncoder,
    EgoEncoder,
    MapEncoder,
    ModelConfig,
    TransformerLayer,
    bev_token_grid,
    check_observation,
    fourier_xy,
    mlp,
)
from rad2cli.sim.types import AGENT_FEATURES, BEVConfig, Observation, ObsConfig, PlanConfig

SCENE_SETS = ("map", "bev", "agent", "agent_map")


class _EncoderRef:
    """The generator a shared D reads its scene tokens from: held outside the module tree,
    so it is in no state dict, not moved by ``.to`` and shared (not copied) by deepcopy."""

    def __init__(self, gen: nn.Module):
        self.gen = gen

    def __deepcopy__(self, memo):
        return self


class DiscriminatorScene:
    """Per-scene key sets, computed once: name → (tokens (B, S, d), mask (B, S))."""

    def __init__(self, sets: dict[str, tuple[torch.Tensor, torch.Tensor]]):
        self.sets = sets


class Discriminator(nn.Module):
    """D_φ(τ | o): ``forward(obs, traj (B, M, Tp, 2), tokens=None) -> scores (B, M)`` in
    [0, 1]; ``tokens``: the generator's (E_scene (B, S_tok, d), mask (B, S_tok)) for a
    shared-encoder D (``cfg.disc_encoder``), else unused."""

    architecture = "rad2.discriminator.cls-xattn.v1"

    def __init__(
        self,
        cfg: ModelConfig = ModelConfig(),
        plan: PlanConfig = PlanConfig(),
        obs: ObsConfig = ObsConfig(),
        bev: BEVConfig = BEVConfig(),
    ):
        super().__init__()
        self.cfg, self.plan_cfg, self.obs_cfg, self.bev_cfg = cfg, plan, obs, bev
        d, tp, h, r = cfg.d_model, plan.num_waypoints, cfg.num_heads, cfg.mlp_ratio
        self.num_waypoints = tp
        self.shared = cfg.disc_encoder == "shared"
        self._encoder: _EncoderRef | None = None
        if not self.shared:  # same classes and attribute names as SceneEncoder, so weights copy across
            self.map_enc = MapEncoder(d)
            self.agent_enc = AgentEncoder(d, obs.history_steps)
            self.bev_enc = BEVEncoder(d, bev, cfg.bev_stem_channels)
        # where the BEV, map and agent tokens lie in the generator's E_scene (SceneEncoder's order)
        nb = bev_token_grid(bev)[0] * bev_token_grid(bev)[1]
        self.token_slices = {"bev": slice(0, nb), "map": slice(nb, nb + obs.num_map),
                             "agent": slice(nb + obs.num_map, nb + obs.num_map + obs.num_agents)}
        self.ego_enc = EgoEncoder(d)

        self.point_mlp = mlp(3 + NUM_FOURIER, d, d)
        self.point_pos = nn.Parameter(torch.randn(tp, d) * 0.02)
        self.cls = nn.Parameter(torch.randn(d) * 0.02)
        self.traj_layers = nn.ModuleList(TransformerLayer(d, h, r, cfg.dropout) for _ in range(cfg.disc_traj_layers))
        self.traj_norm = nn.LayerNorm(d)

        self.null = nn.ParameterDict({k: nn.Parameter(torch.randn(1, d) * 0.02) for k in SCENE_SETS})
        self.agent_map = TransformerLayer(d, h, r, cfg.dropout)  # T_a∩m = Ψ(T*_a, T*_m)
        self.psi = nn.ModuleDict({k: TransformerLayer(d, h, r, cfg.dropout) for k in SCENE_SETS})
        self.head = mlp(len(SCENE_SETS) * d, cfg.disc_fusion_hidden, 1, cfg.dropout)
        self.pair_mlp = mlp(3 * tp + 2, d, d) if cfg.disc_pairwise else None
        self.register_buffer("t_s", torch.arange(1, tp + 1, dtype=torch.float32) * plan.waypoint_dt_s, persistent=False)

    @torch.no_grad()
    def init_from_generator(self, gen: nn.Module) -> None:
        """Copy the generator's map, agent, BEV and ego encoder weights (E*_· ← E_·; a
        shared D has only the ego embedding of its own)."""
        for name in ("ego_enc",) if self.shared else ("map_enc", "agent_enc", "bev_enc", "ego_enc"):
            getattr(self, name).load_state_dict(getattr(gen.encoder, name).state_dict())

    def check_encoder(self, gen: nn.Module) -> None:
        """Refuse a generator whose scene tokens a shared D cannot read (other width,
        observation or BEV layout), naming the discriminator's checkpoint and the field."""
        where = getattr(self, "checkpoint_path", None)
        for field, mine, theirs in (("model.d_model", self.cfg.d_model, gen.cfg.d_model),
                                    ("obs", self.obs_cfg, gen.obs_cfg), ("bev", self.bev_cfg, gen.bev_cfg)):
            if mine != theirs:
                raise Rad2InputError("the shared-encoder discriminator cannot read this generator's scene tokens "
                                     f"({field} differs)", file=where, field=field)

    def attach_encoder(self, gen: nn.Module) -> Discriminator:
        """Shared D: compute scene tokens with ``gen`` wherever none are handed in (training
        on stored decisions). Not a submodule (:class:`_EncoderRef`). No-op for an own D."""
        if self.shared:
            self.check_encoder(gen)
            self._encoder = _EncoderRef(gen)
        return self

    def _with_null(self, name: str, tok: torch.Tensor, mask: torch.Tensor):
        B = tok.shape[0]
        null = self.null[name].expand(B, 1, -1)
        return torch.cat([tok, null], 1), torch.cat([mask, mask.new_ones(B, 1)], 1)

    def encode_scene(self, obs: Observation, tokens: tuple[torch.Tensor, torch.Tensor] | None = None
                     ) -> DiscriminatorScene:
        """Key sets for the four cross-attentions (each with its null token). A shared D
        reads ``tokens`` = the generator's (E_scene (B, S_tok, d), mask (B, S_tok)) for these
        observations, or computes them with the attached generator under no_grad."""
        check_observation(obs, self.obs_cfg, self.bev_cfg)
        if not self.shared:
            t_m = self.map_enc(obs.map_pts, obs.map_kind, obs.map_mask)
            t_a, a_mask = self.agent_enc(obs.agents, obs.agent_kind, obs.agent_mask)
            return self._key_sets(t_m, obs.map_mask, t_a, a_mask, self.bev_enc(obs.bev))
        if tokens is None:
            if self._encoder is None:
                raise RuntimeError("a shared-encoder discriminator needs its generator's scene tokens: pass tokens "
                                   "or attach_encoder(generator) first")
            with torch.no_grad():
                tokens = self._encoder.gen.encode_scene(obs)
        tok, mask = tokens[0].detach(), tokens[1]
        if tok.shape[:2] != mask.shape or tok.shape[2] != self.cfg.d_model or mask.shape[1] < self.token_slices["agent"].stop:
            raise ValueError(f"scene tokens {tuple(tok.shape)} / mask {tuple(mask.shape)} are not the generator's E_scene")
        sl = self.token_slices
        return self._key_sets(tok[:, sl["map"]], mask[:, sl["map"]], tok[:, sl["agent"]], mask[:, sl["agent"]],
                              tok[:, sl["bev"]])

    def _key_sets(self, t_m, m_mask, t_a, a_mask, t_b) -> DiscriminatorScene:
        """Map tokens (B, Nm, d) and mask, agent tokens (B, Na, d) and mask, BEV tokens
        (B, Nb, d) → the four key sets, agent×map included."""
        m_kv = self._with_null("map", t_m, m_mask)
        # Agents attend to the map (padded agents' outputs are masked out below).
        t_am = self.agent_map(t_a, m_kv[1], keys=m_kv[0]) * a_mask[..., None]
        sets = {
            "map": m_kv,
            "bev": self._with_null("bev", t_b, torch.ones(t_b.shape[:2], dtype=torch.bool, device=t_b.device)),
            "agent": self._with_null("agent", t_a, a_mask),
            "agent_map": self._with_null("agent_map", t_am, a_mask),
        }
        return DiscriminatorScene(sets)

    def encode_trajectories(self, traj: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """traj (B, M, Tp, 2), ego (B, 3) → Q_τ (B, M, d)."""
        B, M, tp, _ = traj.shape
        t = (self.t_s / self.t_s[-1]).expand(B, M, tp)[..., None]
        feat = torch.cat([traj / POS_SCALE_M, t, fourier_xy(traj)], -1)
        x = self.point_mlp(feat) + self.point_pos  # (B, M, Tp, d)
        cls = (self.cls + self.ego_enc(ego))[:, None].expand(B, M, 1, -1)  # (B, M, 1, d)
        x = torch.cat([cls, x], 2).reshape(B * M, tp + 1, -1)
        n = len(self.traj_layers)
        for i, layer in enumerate(self.traj_layers):
            x = layer(x, num_queries=1 if i == n - 1 else None)  # last layer: only [cls] is read
        return self.traj_norm(x[:, 0]).view(B, M, -1)

    _AX = [AGENT_FEATURES.index(f) for f in ("x", "y")]
    _AV = [AGENT_FEATURES.index(f) for f in ("vx", "vy")]
    _AS = [AGENT_FEATURES.index(f) for f in ("length", "width")]

    def pair_clearance(self, obs: Observation, traj: torch.Tensor) -> torch.Tensor:
        """(B, M, d): per candidate, the max over agents observed now of an MLP of the
        waypoints (B, M, Tp, 2) relative to each agent's constant-velocity forecast."""
        now = obs.agents[:, :, -1]  # (B, N, F), ego frame
        valid = obs.agent_mask[:, :, -1]  # (B, N)
        fut = now[..., None, self._AX] + now[..., None, self._AV] * self.t_s[None, None, :, None]  # (B, N, Tp, 2)
        rel = traj[:, :, None] - fut[:, None]  # (B, M, N, Tp, 2)
        dist = rel.norm(dim=-1, keepdim=True)
        B, M, N = rel.shape[:3]
        size = (now[..., self._AS] / SIZE_SCALE_M)[:, None].expand(B, M, N, 2)
        feat = torch.cat([(torch.cat([rel, dist], -1) / POS_SCALE_M).flatten(-2), size], -1)
        e = self.pair_mlp(feat)  # (B, M, N, d)
        e = e.masked_fill(~valid[:, None, :, None], float("-inf")).amax(2)
        return torch.where(torch.isfinite(e), e, torch.zeros_like(e))

    def logits_from_scene(self, scene: DiscriminatorScene, obs: Observation, traj: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid scores (B, M) for an already encoded scene."""
        if traj.ndim != 4 or traj.shape[0] != obs.batch_size or traj.shape[2:] != (self.num_waypoints, 2):
            raise ValueError(
                f"traj: trajectory shape {tuple(traj.shape)} is not (B, M, {self.num_waypoints}, 2)"
            )
        q = self.encode_trajectories(traj, obs.ego)
        if self.pair_mlp is not None:
            q = q + self.pair_clearance(obs, traj)
        outs = [self.psi[k](q, scene.sets[k][1], keys=scene.sets[k][0]) for k in SCENE_SETS]
        return self.head(torch.cat(outs, -1)).squeeze(-1)

    def logits(self, obs: Observation, traj: torch.Tensor,
               tokens: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """Pre-sigmoid scores (B, M), computed on the model's device and returned on the
        observation's (rad2cli.models.device). ``tokens``: the generator's scene tokens
        for a shared D (:meth:`encode_scene`)."""
        home = obs.bev.device
        obs, traj = to_device(self.t_s.device, obs, traj)
        if tokens is not None:
            tokens = to_device(self.t_s.device, *tokens)
        return self.logits_from_scene(self.encode_scene(obs, tokens), obs, traj).to(home)

    def forward(self, obs: Observation, traj: torch.Tensor,
                tokens: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """Scores s(τ) = σ(logit) ∈ [0, 1], shape (B, M)."""
        return torch.sigmoid(self.logits(obs, traj, tokens))
