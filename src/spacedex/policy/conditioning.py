"""Observation tokens C_obs: vision, proprio and tactile tokens and wrist-centric cross-attention.

Token layout for each observation step (concatenated over the n_obs_steps steps):

    [ f'_wrist (P) | f_head (P) | mask geometry (1, only with mask_geometry_token) | proprio (1)
      | tactile (1, only with use_tactile) | goal (1, only with goal_vector) ]

The mask geometry token is typed as a head token: it comes from the external camera, so it is
weighted and dropped with that camera's patches. The goal token is typed as proprio: it is
measured once per sub-task and kept when the camera's images are dropped, like the joints.

With ``conditioning="wrist_xattn"`` the wrist tokens are first refined by
f'_wrist = f_wrist + Attn(Q=f_wrist, K=V=f_ctx), f_ctx = head + proprio + tactile tokens. With
``"concat"`` they are passed on as they are (the baseline / ablation).

Every token carries an additive attention-logit bias used wherever the tokens are keys:
log(w_wrist) for wrist tokens, log(w_head) for head tokens, 0 otherwise, and -inf for the head
tokens of a sample whose external camera was dropped. A log-weight bias multiplies each token's
unnormalised attention weight by w, so w_wrist=2 gives a wrist token twice the pull of an
equally similar head token.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from spacedex.policy.attention import Attention
from spacedex.policy.config import MASK_GEOMETRY_DIM, PolicyConfig
from spacedex.policy.vision import VisionEncoder, mask_geometry

TOKEN_WRIST, TOKEN_HEAD, TOKEN_PROPRIO, TOKEN_TACTILE = range(4)


class ObsEncoding(NamedTuple):
    tokens: torch.Tensor  # (B, S, D)
    bias: torch.Tensor  # (B, S) additive attention-logit bias
    # (B, cfg.lowdim_dim) proprio, tactile and mask geometry of every step (adaln_lowdim only);
    # the geometry is zero where the external camera is dropped.
    lowdim: torch.Tensor | None = None


def _mlp(d_in: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d), nn.GELU(), nn.Linear(d, d))


class WristCentricAttention(nn.Module):
    """f'_wrist = f_wrist + Attention(Q=f_wrist, K=V=f_ctx) (pre-norm, one residual)."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(cfg.d_model)
        self.norm_kv = nn.LayerNorm(cfg.d_model)
        self.attn = Attention(cfg.d_model, cfg.xattn_heads, dropout=cfg.dropout)

    def forward(
        self, wrist: torch.Tensor, ctx: torch.Tensor, ctx_bias: torch.Tensor
    ) -> torch.Tensor:
        return wrist + self.attn(self.norm_q(wrist), context=self.norm_kv(ctx), bias=ctx_bias)


class ObservationEncoder(nn.Module):
    def __init__(self, cfg: PolicyConfig, load_pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.vision = VisionEncoder(cfg, load_pretrained)
        self.proprio_proj = _mlp(cfg.proprio_dim, d)
        self.tactile_proj = _mlp(cfg.tactile_dim, d) if cfg.use_tactile else None
        self.geometry_proj = _mlp(MASK_GEOMETRY_DIM, d) if cfg.mask_geometry_token else None
        self.goal_proj = _mlp(cfg.goal_dim, d) if cfg.goal_vector else None
        self.type_embed = nn.Embedding(4, d)
        self.view_embed = nn.Embedding(cfg.n_head_views, d) if cfg.view_embedding else None
        self.step_embed = nn.Parameter(torch.zeros(cfg.n_obs_steps, d))
        self.wrist_xattn = WristCentricAttention(cfg) if cfg.conditioning == "wrist_xattn" else None
        self.out_norm = nn.LayerNorm(d)
        n_p = cfg.n_patches
        # Token type ids of one observation step, in the order of the module docstring.
        types = [TOKEN_WRIST] * n_p + [TOKEN_HEAD] * n_p
        if self.geometry_proj is not None:
            types.append(TOKEN_HEAD)
        types.append(TOKEN_PROPRIO)
        if cfg.use_tactile:
            types.append(TOKEN_TACTILE)
        if cfg.goal_vector:
            types.append(TOKEN_PROPRIO)
        self.register_buffer("token_types", torch.tensor(types), persistent=False)
        log_w = torch.zeros(4)
        log_w[TOKEN_WRIST] = math.log(cfg.w_wrist)
        log_w[TOKEN_HEAD] = math.log(cfg.w_head)
        self.register_buffer("type_log_weight", log_w, persistent=False)

    @property
    def tokens_per_step(self) -> int:
        return int(self.token_types.numel())

    def forward(self, obs: dict[str, torch.Tensor], head_keep: torch.Tensor) -> ObsEncoding:
        """obs: head_rgb/wrist_rgb (B, T, H, W, 3) uint8 (or head_tokens/wrist_tokens (B, T, P,
        vision_width), a frozen backbone's cached tokens), head_mask (B, T, H, W) uint8,
        proprio (B, T, P), tactile (B, T, 5) and goal (B, T, cfg.goal_dim, goal_vector only)
        normalised, view (B,) long.
        head_keep: (B,) bool, False where the external camera is dropped."""
        cfg = self.cfg
        b, t = obs["proprio"].shape[:2]
        flat = lambda x: x.flatten(0, 1)  # noqa: E731 - (B, T, ...) -> (B*T, ...)
        mask = flat(obs["head_mask"]) if cfg.use_mask else None
        if "head_tokens" in obs:  # a frozen backbone's cached tokens (policy.feature_cache)
            tokens = {"head_tokens": flat(obs["head_tokens"]), "wrist_tokens": flat(obs["wrist_tokens"])}  # fmt: skip
            f_head, f_wrist = self.vision(None, mask, None, **tokens)
        else:
            f_head, f_wrist = self.vision(flat(obs["head_rgb"]), mask, flat(obs["wrist_rgb"]))
        geometry = mask_geometry(mask) if self.geometry_proj is not None else None
        if geometry is not None:
            # The centroid means a different place in each view, so it gets the view embedding.
            f_head = torch.cat([f_head, self.geometry_proj(geometry)[:, None]], dim=1)
        if self.view_embed is not None:
            f_head = f_head + self.view_embed(obs["view"]).repeat_interleave(t, 0)[:, None, :]
        parts = [f_wrist, f_head, self.proprio_proj(flat(obs["proprio"]))[:, None, :]]
        if self.tactile_proj is not None:
            parts.append(self.tactile_proj(flat(obs["tactile"]))[:, None, :])
        if self.goal_proj is not None:
            parts.append(self.goal_proj(flat(obs["goal"]))[:, None, :])
        x = torch.cat(parts, dim=1)  # (B*T, S1, D)
        x = x + self.type_embed(self.token_types)[None]
        x = x.view(b, t, -1, cfg.d_model) + self.step_embed[-t:, None, :]

        types = self.token_types.repeat(t)  # (S,)
        bias = self.type_log_weight[types].expand(b, -1).clone()
        dropped = (~head_keep)[:, None] & (types == TOKEN_HEAD)[None, :]
        bias = bias.masked_fill(dropped, float("-inf"))
        x = x.reshape(b, t * self.tokens_per_step, cfg.d_model)

        if self.wrist_xattn is not None:
            is_wrist = types == TOKEN_WRIST
            wrist, ctx = x[:, is_wrist], x[:, ~is_wrist]
            # Only absence matters inside f_ctx; the camera weights act in the DiT, where both
            # cameras compete for attention.
            ctx_bias = torch.where(bias[:, ~is_wrist].isinf(), bias[:, ~is_wrist], 0.0)
            x = x.clone()
            x[:, is_wrist] = self.wrist_xattn(wrist, ctx, ctx_bias)
        lowdim = self._lowdim(obs, geometry, head_keep) if cfg.adaln_lowdim else None
        return ObsEncoding(self.out_norm(x), bias, lowdim)

    def _lowdim(
        self, obs: dict[str, torch.Tensor], geometry: torch.Tensor | None, head_keep: torch.Tensor
    ) -> torch.Tensor:
        """(B, lowdim_dim): the steps' proprio [, tactile] [, mask geometry] [, goal],
        flattened."""
        parts = [obs["proprio"]]
        if self.cfg.use_tactile:
            parts.append(obs["tactile"])
        if geometry is not None:
            b, t = obs["proprio"].shape[:2]
            parts.append(geometry.view(b, t, -1) * head_keep[:, None, None])
        if self.goal_proj is not None:
            parts.append(obs["goal"])
        return torch.cat(parts, dim=-1).flatten(1)
