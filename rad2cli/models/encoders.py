"""Scene encoders shared by the generator and the discriminator (paper Sec. 3.1.1).

E_m (map polylines), E_a (agents), E_n (route), a BEV CNN and an ego-state embedding
turn an :class:`~rad2cli.sim.types.Observation` into tokens; the fusion module F runs a
small transformer over their concatenation to give ``E_scene``.

Every token set comes with a validity mask (True = present). Padded elements are zeroed
before and after their encoder and are excluded from attention as keys, so changing a
padded entry never changes a valid output. BEV and ego tokens are always valid, so a
scene always has at least one key.

:class:`ModelConfig` lives here because every model module builds on these encoders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from rad2cli.errors import Rad2InputError
from rad2cli.models.linear import MLP, Linear
from rad2cli.sim.types import (
    AGENT_FEATURES,
    AGENT_KINDS,
    MAP_TOKEN_KINDS,
    BEVConfig,
    Observation,
    ObsConfig,
)


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and diffusion settings of the generator and the discriminator.

    Residual normalisation: the generator models ``(traj - cv) / scale(t)`` where ``cv``
    is the constant-velocity extrapolation (ego speed × t along +x) and
    ``scale_axis(t) = res_scale_floor_m + res_scale_<axis>_m_s2 * t**2`` (t in s after
    now). The t² growth matches the residual of a constant acceleration / yaw-rate
    manoeuvre (0.5·a·t²; 0.5·v·ω·t² laterally); the defaults give ~unit-scale residuals
    for |a| ≲ 1 m/s² and moderate lane changes / curves over a 4 s horizon
    (x: 0.2 m at 0 s → 8.2 m at 4 s; y: 0.2 m → 4.2 m).
    """

    d_model: int = 128
    """Token width of every encoder, the fusion transformer and the DiT."""
    num_heads: int = 4
    """Attention heads (d_model must be divisible by it)."""
    mlp_ratio: int = 2
    """Hidden width of transformer MLPs, as a multiple of d_model."""
    fusion_layers: int = 1
    """Transformer-encoder layers of the fusion module F."""
    dit_layers: int = 4
    """DiT blocks (adaLN MLP + cross-attention to E_scene) of the denoiser."""
    dropout: float = 0.0
    """Dropout in attention outputs and MLPs (training only)."""
    route_chunk: int = 5
    """Consecutive route points per route token (E_n)."""
    bev_stem_channels: tuple[int, int] = (32, 64)
    """Channels of the first two BEV CNN stages (strides 4 and 2); the third gives d_model
    at stride 2, i.e. one token per 16×16 px patch (8×8 = 64 tokens at 128×128 px)."""

    # --- diffusion -------------------------------------------------------------------
    train_steps: int = 100
    """Diffusion steps T of the (discrete, cosine) training schedule."""
    sample_steps: int = 10
    """Default DDIM steps K at inference (1 ≤ K ≤ train_steps)."""
    num_candidates: int = 32
    """Default candidates M per scene at inference (1 ≤ M ≤ 1024)."""
    il_draws_per_scene: int = 4
    """Noise draws (each with its own diffusion time) per scene and training step; they
    share one scene encoding, so extra draws are cheap."""
    x0_clip: float = 5.0
    """Predicted normalised residuals are clamped to ±x0_clip during sampling."""
    res_scale_floor_m: float = 0.2
    """Residual scale at t = 0 (m), both axes."""
    res_scale_x_m_s2: float = 0.5
    """Longitudinal residual scale growth (m/s²): scale_x(t) = floor + this · t²."""
    res_scale_y_m_s2: float = 0.25
    """Lateral residual scale growth (m/s²): scale_y(t) = floor + this · t²."""
    sampler: str = "ddim"
    """What the generator is trained for and samples with (rad2cli.models.generator):
    "ddim" (from pure noise, K = ``sample_steps``, the paper's setting) or "truncated"
    (DiffusionDrive: from anchors + a little noise at ``trunc_step``, K =
    ``trunc_sample_steps``; anchors fitted at pretraining, stored in the checkpoint)."""
    num_anchors: int = 20
    """Anchors N_a of the truncated sampler: K-means centres of the training clips' expert
    futures in the normalised residual space (rad2cli.models.anchors). Truncated only."""
    trunc_step: int = 10
    """Truncation level: the diffusion time t_trunc (0 ≤ t_trunc < train_steps) where the
    truncated schedule starts. Training draws t ~ U{0..t_trunc} around the nearest anchor;
    sampling starts from √ᾱ·anchor + √(1-ᾱ)·ε at t_trunc (T = 100: ᾱ = 0.968, noise std
    0.18 in normalised units; DiffusionDrive truncates at 50 of 1000). Truncated only."""
    trunc_sample_steps: int = 2
    """Default steps K of the truncated sampler (1 ≤ K ≤ trunc_step + 1). Truncated only."""
    anchor_draw: str = "learned"
    """How the truncated sampler spreads M candidates over the anchors
    (rad2cli.models.anchors): "learned" (by the generator's p(anchor | scene)) or "uniform"
    (every anchor alike: M ≥ N_a repeats them, M < N_a a seeded subset). Truncated only."""
    anchor_cls_weight: float = 1.0
    """Weight of the anchor classifier's cross-entropy (target: the anchor nearest the
    expert) beside the denoising MSE (1.0 against 0.1: mean ADE 3.16 → 2.71 m, best-of-32
    0.76 → 0.64 m in one small run, docs/sampler.md). Truncated only."""

    # --- discriminator ----------------------------------------------------------------
    disc_traj_layers: int = 1
    """Transformer layers over [cls] + trajectory points (Q_τ encoder)."""
    disc_fusion_hidden: int = 256
    """Hidden width of the score MLP Φ over [O_m; O_b; O_a; O_a∩m]."""
    disc_pairwise: bool = False
    """Add candidate–agent clearance features to Q_τ (see rad2cli.models.discriminator);
    ``rad2 rl`` turns it on unless ``--no-disc-pairwise`` (off here: the paper's D)."""
    disc_encoder: str = "own"
    """Where D's scene tokens come from (rad2cli.models.discriminator): "own" (its own map,
    agent and BEV encoders, the paper's D) or "shared" (the generator's E_scene, computed
    once per decision and read detached, i.e. G's encoder frozen for D; D keeps only its
    candidate head). Left out of a checkpoint's configs when "own", so those are unchanged."""

    def __post_init__(self) -> None:
        if self.d_model < 8 or self.d_model % self.num_heads != 0:
            raise Rad2InputError(
                f"d_model={self.d_model} must be ≥ 8 and divisible by num_heads={self.num_heads}",
                field="d_model",
            )
        for name in ("mlp_ratio", "dit_layers", "route_chunk", "train_steps", "il_draws_per_scene"):
            if getattr(self, name) < 1:
                raise Rad2InputError(f"{name} must be ≥ 1", field=name)
        if self.fusion_layers < 0 or self.disc_traj_layers < 0:
            raise Rad2InputError("layer counts must be ≥ 0", field="fusion_layers")
        if not 1 <= self.sample_steps <= self.train_steps:
            raise Rad2InputError(
                f"sample_steps={self.sample_steps} must be in 1..train_steps={self.train_steps}",
                field="sample_steps",
            )
        if not 1 <= self.num_candidates <= 1024:
            raise Rad2InputError("num_candidates must be in 1..1024", field="num_candidates")
        if not 0.0 <= self.dropout < 1.0:
            raise Rad2InputError("dropout must be in [0, 1)", field="dropout")
        if self.disc_encoder not in DISC_ENCODERS:
            raise Rad2InputError(f"disc_encoder={self.disc_encoder!r} must be one of {', '.join(DISC_ENCODERS)}",
                                 field="disc_encoder")
        if self.sampler not in SAMPLERS:
            raise Rad2InputError(f"sampler={self.sampler!r} must be one of {', '.join(SAMPLERS)}", field="sampler")
        if self.sampler == "truncated":  # checked only when used: a ddim model with train_steps ≤ 10 stays valid
            if not 1 <= self.num_anchors <= 1024:
                raise Rad2InputError("num_anchors must be in 1..1024", field="num_anchors")
            if not 0 <= self.trunc_step < self.train_steps:
                raise Rad2InputError(f"trunc_step={self.trunc_step} must be in 0..train_steps-1={self.train_steps - 1}",
                                     field="trunc_step")
            if self.anchor_draw not in ANCHOR_DRAWS:
                raise Rad2InputError(f"anchor_draw={self.anchor_draw!r} must be one of {', '.join(ANCHOR_DRAWS)}",
                                     field="anchor_draw")
            if not self.anchor_cls_weight >= 0:
                raise Rad2InputError("anchor_cls_weight must be ≥ 0", field="anchor_cls_weight")
            if not 1 <= self.trunc_sample_steps <= self.trunc_step + 1:
                raise Rad2InputError(f"trunc_sample_steps={self.trunc_sample_steps} must be in 1..trunc_step+1="
                                     f"{self.trunc_step + 1}", field="trunc_sample_steps")


SAMPLERS = ("ddim", "truncated")
"""Samplers of :class:`ModelConfig` ``sampler`` (rad2cli.models.generator)."""
ANCHOR_DRAWS = ("learned", "uniform")
"""Values of :class:`ModelConfig` ``anchor_draw`` (rad2cli.models.anchors)."""
DISC_ENCODERS = ("own", "shared")
"""Values of :class:`ModelConfig` ``disc_encoder`` (rad2cli.models.discriminator)."""


def check_sampler_name(sampler: str | None) -> None:
    """Refuse a ``--sampler`` that is neither None (the model's own) nor one of :data:`SAMPLERS`."""
    if sampler is not None and sampler not in SAMPLERS:
        raise Rad2InputError(f"--sampler must be one of {', '.join(SAMPLERS)}, not {sampler!r}", field="sampler")


# Fixed input scales so that every encoder sees O(1) features (metres → tens of metres).
POS_SCALE_M = 10.0
"""Ego-frame positions are divided by this (m)."""
VEL_SCALE_M_S = 10.0
SIZE_SCALE_M = 5.0
EGO_SCALE = (10.0, 3.0, 0.5)
"""Scales of ego speed (m/s), acceleration (m/s²), yaw rate (rad/s)."""


FOURIER_PERIODS_M = (64.0, 32.0, 16.0, 8.0, 4.0, 2.0)
"""Periods of the fixed sinusoidal features of ego-frame positions (m). BEV patch
centres and trajectory waypoints use the same basis, so attention between a trajectory
query and BEV keys can match positions from the start of training."""


def fourier_xy(xy: torch.Tensor) -> torch.Tensor:
    """(..., 2) metres → (..., 4 · len(FOURIER_PERIODS_M)) sin/cos features."""
    freqs = 2 * math.pi / torch.tensor(FOURIER_PERIODS_M, dtype=xy.dtype, device=xy.device)
    arg = (xy[..., None] * freqs).flatten(-2)
    return torch.cat([arg.sin(), arg.cos()], -1)


NUM_FOURIER = 4 * len(FOURIER_PERIODS_M)


def mlp(d_in: int, d_hidden: int, d_out: int, dropout: float = 0.0) -> MLP:
    """Two-layer GELU MLP (rad2cli.models.linear: inference on oneDNN)."""
    return MLP(d_in, d_hidden, d_out, dropout)


# ----------------------------------------------------------------------------- attention


class MultiheadCrossAttention(nn.Module):
    """Multi-head attention with separate query and key/value inputs (no bias tricks).

    ``kv(keys)`` projects keys once so callers can cache it (the DiT reuses the scene's
    K/V across candidates and denoising steps). Masks: ``key_mask`` (B, S) bool, True =
    attend; every row must have at least one True.
    """

    def __init__(self, d: int, heads: int, dropout: float = 0.0):
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q = Linear(d, d)
        self.kv_proj = Linear(d, 2 * d)
        self.out = Linear(d, d)
        self.dropout = dropout

    def kv(self, keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """keys (B, S, d) → K, V each (B, heads, S, dh)."""
        B, S, _ = keys.shape
        k, v = self.kv_proj(keys).view(B, S, 2, self.h, self.dh).permute(2, 0, 3, 1, 4).unbind(0)
        return k, v

    def attend(self, queries: torch.Tensor, kv: tuple[torch.Tensor, torch.Tensor], key_mask: torch.Tensor | None) -> torch.Tensor:
        """queries (B, Q, d), cached kv → (B, Q, d). Each query is independent of the others."""
        B, Q, d = queries.shape
        q = self.q(queries).view(B, Q, self.h, self.dh).transpose(1, 2)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        o = F.scaled_dot_product_attention(
            q, kv[0], kv[1], attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.out(o.transpose(1, 2).reshape(B, Q, d))

    def forward(self, queries: torch.Tensor, keys: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.attend(queries, self.kv(keys), key_mask)


class TransformerLayer(nn.Module):
    """Pre-norm transformer layer: self-attention (or cross-attention when ``keys`` is
    given) then an MLP, both residual."""

    def __init__(self, d: int, heads: int, mlp_ratio: int, dropout: float = 0.0):
        super().__init__()
        self.norm_q = nn.LayerNorm(d)
        self.norm_kv = nn.LayerNorm(d)
        self.attn = MultiheadCrossAttention(d, heads, dropout)
        self.norm_mlp = nn.LayerNorm(d)
        self.mlp = mlp(d, mlp_ratio * d, d, dropout)

    def forward(
        self,
        x: torch.Tensor,
        key_mask: torch.Tensor | None = None,
        keys: torch.Tensor | None = None,
        num_queries: int | None = None,
    ) -> torch.Tensor:
        """x (B, Q, d); keys (B, S, d) or None (self-attention); key_mask (B, S).

        ``num_queries`` (self-attention only): update and return just the first n
        positions — identical to running the full layer and slicing, but skips the
        work for outputs nobody reads (e.g. everything but [cls] in a last layer).
        """
        q = self.norm_q(x)
        kv = q if keys is None else self.norm_kv(keys)
        if num_queries is not None:
            x, q = x[:, :num_queries], q[:, :num_queries]
        x = x + self.attn(q, kv, key_mask)
        return x + self.mlp(self.norm_mlp(x))


# ----------------------------------------------------------------------------- encoders


class MapEncoder(nn.Module):
    """E_m: map polylines → one token per element (PointNet: per-point MLP, max over
    points, + kind embedding).

    pts (B, Nm, P, 2), kind (B, Nm) int, mask (B, Nm) bool → tokens (B, Nm, d), zero
    where masked. Point features: position and the step to the next point (direction).
    """

    def __init__(self, d: int):
        super().__init__()
        self.point_mlp = mlp(4, d, d)
        self.kind = nn.Embedding(len(MAP_TOKEN_KINDS), d)
        self.out = mlp(d, d, d)

    def forward(self, pts: torch.Tensor, kind: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        m = mask[..., None, None].to(pts.dtype)
        pts = pts * m / POS_SCALE_M  # padded elements → zeros (arbitrary padding can't leak)
        step = torch.diff(pts, dim=-2, append=pts[..., -1:, :])
        feat = self.point_mlp(torch.cat([pts, step], -1)).amax(dim=-2)
        kind = kind.clamp(0, len(MAP_TOKEN_KINDS) - 1) * mask
        return self.out(feat + self.kind(kind)) * mask[..., None]


class AgentEncoder(nn.Module):
    """E_a: agents → one token per agent (MLP over the flattened masked history + kind
    embedding).

    agents (B, Na, Th, F), kind (B, Na), mask (B, Na, Th) → tokens (B, Na, d) and token
    mask (B, Na) = observed at any history step; tokens are zero where masked.
    """

    FEATURE_SCALE = {"x": POS_SCALE_M, "y": POS_SCALE_M, "cos_yaw": 1.0, "sin_yaw": 1.0,
                     "vx": VEL_SCALE_M_S, "vy": VEL_SCALE_M_S, "length": SIZE_SCALE_M, "width": SIZE_SCALE_M}

    def __init__(self, d: int, history_steps: int):
        super().__init__()
        nf = len(AGENT_FEATURES)
        self.register_buffer(
            "scale", torch.tensor([1.0 / self.FEATURE_SCALE[f] for f in AGENT_FEATURES]), persistent=False
        )
        self.hist_mlp = mlp(history_steps * (nf + 1), 2 * d, d)
        self.kind = nn.Embedding(len(AGENT_KINDS), d)
        self.out = mlp(d, d, d)

    def forward(self, agents: torch.Tensor, kind: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, Na, Th, _ = agents.shape
        m = mask[..., None].to(agents.dtype)
        feat = torch.cat([agents * self.scale * m, m], -1).reshape(B, Na, -1)
        token_mask = mask.any(-1)
        kind = kind.clamp(0, len(AGENT_KINDS) - 1) * token_mask
        tok = self.out(self.hist_mlp(feat) + self.kind(kind))
        return tok * token_mask[..., None], token_mask


class RouteEncoder(nn.Module):
    """E_n: route points → one token per chunk of ``chunk`` consecutive points (MLP over
    the flattened masked chunk + chunk-index embedding).

    route (B, Pr, 2), mask (B, Pr) → tokens (B, ceil(Pr/chunk), d), token mask (any
    point valid); tokens are zero where masked.
    """

    def __init__(self, d: int, route_points: int, chunk: int):
        super().__init__()
        self.chunk = chunk
        self.num_tokens = math.ceil(route_points / chunk)
        self.chunk_mlp = mlp(chunk * 3, 2 * d, d)
        self.pos = nn.Parameter(torch.zeros(self.num_tokens, d))
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, route: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        B, Pr, _ = route.shape
        pad = self.num_tokens * self.chunk - Pr
        m = mask.to(route.dtype)[..., None]
        feat = torch.cat([route * m / POS_SCALE_M, m], -1)
        if pad:
            feat = F.pad(feat, (0, 0, 0, pad))
            mask = F.pad(mask, (0, pad))
        feat = feat.reshape(B, self.num_tokens, self.chunk * 3)
        token_mask = mask.reshape(B, self.num_tokens, self.chunk).any(-1)
        tok = self.chunk_mlp(feat) + self.pos
        return tok * token_mask[..., None], token_mask


BEV_PATCH_PX = 16
"""Pixels per side of one BEV token (the BEV CNN's total stride)."""


def bev_token_grid(bev: BEVConfig) -> tuple[int, int]:
    """(rows, cols) of the BEV tokens of a raster of ``bev``'s size."""
    return bev.height_px // BEV_PATCH_PX, bev.width_px // BEV_PATCH_PX


class BEVEncoder(nn.Module):
    """T_b: BEV raster/features (B, C, H, W) → (B, H/16 · W/16, d) tokens via a strided
    CNN (s4, s2, s2) plus a 2-D positional embedding (learned per patch + a learned
    projection of the patch centre's Fourier features). H and W must be multiples of 16."""

    def __init__(self, d: int, bev: BEVConfig, stem: tuple[int, int]):
        super().__init__()
        if bev.height_px % 16 or bev.width_px % 16:
            raise Rad2InputError("BEV height and width must be multiples of 16 px", field="height_px")
        c = len(bev.channels)
        self.cnn = nn.Sequential(
            nn.Conv2d(c, stem[0], 4, stride=4), nn.GELU(),
            nn.Conv2d(stem[0], stem[1], 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(stem[1], d, 3, stride=2, padding=1),
        )
        self.grid = bev_token_grid(bev)
        self.pos = nn.Parameter(torch.zeros(self.grid[0] * self.grid[1], d))
        nn.init.normal_(self.pos, std=0.02)
        # Patch centres in ego-frame metres (row-major like the flattened CNN output).
        rows = torch.arange(self.grid[0], dtype=torch.float32) * 16 + 7.5
        cols = torch.arange(self.grid[1], dtype=torch.float32) * 16 + 7.5
        r, c = torch.meshgrid(rows, cols, indexing="ij")
        xy = torch.stack([(bev.ego_row_px - r) * bev.resolution_m, (bev.ego_col_px - c) * bev.resolution_m], -1)
        self.register_buffer("centre_feat", fourier_xy(xy.reshape(-1, 2)), persistent=False)
        self.pos_proj = Linear(NUM_FOURIER, d)
        self.norm = nn.LayerNorm(d)

    @property
    def num_tokens(self) -> int:
        return self.grid[0] * self.grid[1]

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        x = self.cnn(bev).flatten(2).transpose(1, 2)  # (B, h*w, d), row-major over the grid
        return self.norm(x + self.pos + self.pos_proj(self.centre_feat))


class EgoEncoder(nn.Module):
    """Ego state (B, 3) speed/accel/yaw-rate → one token (B, 1, d)."""

    def __init__(self, d: int):
        super().__init__()
        self.register_buffer("scale", 1.0 / torch.tensor(EGO_SCALE), persistent=False)
        self.mlp = mlp(3, d, d)

    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        return self.mlp(ego * self.scale)[:, None, :]


# ----------------------------------------------------------------------------- fusion

TOKEN_TYPES = ("bev", "map", "agent", "route", "ego")


class SceneEncoder(nn.Module):
    """The generator's scene encoder: E_m, E_a, E_n, BEV CNN, ego embedding and the fusion
    module F.

    ``forward(obs) -> (E_scene (B, S_tok, d), mask (B, S_tok))`` with tokens ordered
    [bev | map | agent | route | ego]; S_tok = H·W/256 + Nm + Na + ceil(Pr/chunk) + 1.
    """

    def __init__(self, cfg: ModelConfig, obs: ObsConfig, bev: BEVConfig):
        super().__init__()
        d = cfg.d_model
        self.map_enc = MapEncoder(d)
        self.agent_enc = AgentEncoder(d, obs.history_steps)
        self.route_enc = RouteEncoder(d, obs.route_points, cfg.route_chunk)
        self.bev_enc = BEVEncoder(d, bev, cfg.bev_stem_channels)
        self.ego_enc = EgoEncoder(d)
        self.type_emb = nn.Embedding(len(TOKEN_TYPES), d)
        self.layers = nn.ModuleList(
            TransformerLayer(d, cfg.num_heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.fusion_layers)
        )
        self.norm = nn.LayerNorm(d)
        counts = (self.bev_enc.num_tokens, obs.num_map, obs.num_agents, self.route_enc.num_tokens, 1)
        self.register_buffer(
            "type_ids", torch.repeat_interleave(torch.arange(len(TOKEN_TYPES)), torch.tensor(counts)), persistent=False
        )
        self.num_tokens = sum(counts)

    def forward(self, obs: Observation) -> tuple[torch.Tensor, torch.Tensor]:
        B = obs.batch_size
        t_b = self.bev_enc(obs.bev)
        t_m = self.map_enc(obs.map_pts, obs.map_kind, obs.map_mask)
        t_a, a_mask = self.agent_enc(obs.agents, obs.agent_kind, obs.agent_mask)
        t_n, n_mask = self.route_enc(obs.route, obs.route_mask)
        t_e = self.ego_enc(obs.ego)
        x = torch.cat([t_b, t_m, t_a, t_n, t_e], 1) + self.type_emb(self.type_ids)
        ones = torch.ones(B, t_b.shape[1], dtype=torch.bool, device=x.device)
        mask = torch.cat([ones, obs.map_mask, a_mask, n_mask, ones[:, :1]], 1)
        for layer in self.layers:
            x = layer(x, mask)
        # Zero padded tokens: they are never attended to, but zeros keep outputs tidy.
        return self.norm(x) * mask[..., None], mask


def check_observation(obs: Observation, obs_cfg: ObsConfig, bev_cfg: BEVConfig) -> None:
    """Raise ValueError naming the field whose shape disagrees with the configs (a programming
    error, not user input: it must not delete the run it happens in)."""
    B = obs.batch_size
    expected = {
        "bev": (B, len(bev_cfg.channels), bev_cfg.height_px, bev_cfg.width_px),
        "map_pts": (B, obs_cfg.num_map, obs_cfg.map_points, 2),
        "map_kind": (B, obs_cfg.num_map),
        "map_mask": (B, obs_cfg.num_map),
        "agents": (B, obs_cfg.num_agents, obs_cfg.history_steps, len(AGENT_FEATURES)),
        "agent_kind": (B, obs_cfg.num_agents),
        "agent_mask": (B, obs_cfg.num_agents, obs_cfg.history_steps),
        "route": (B, obs_cfg.route_points, 2),
        "route_mask": (B, obs_cfg.route_points),
        "ego": (B, 3),
    }
    for name, shape in expected.items():
        got = tuple(getattr(obs, name).shape)
        if got != shape:
            raise ValueError(f"observation field {name}: shape {got} does not match the model's {shape}")
