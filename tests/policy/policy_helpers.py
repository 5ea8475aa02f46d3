"""Tiny randomly initialised policies of the real classes, and matching observations."""

from __future__ import annotations

import numpy as np
import torch

from spacedex.policy import PolicyConfig, SpaceDexPolicy, cpu_config

# The paper's inputs and joint-space chunks instead of the cpu preset's goal vector and site
# frame: synthetic datasets have no scene to measure a goal from. Tests of those switches set
# them on again.
PLAIN_INPUTS = dict(goal_vector=False, action_frame="relative", adaln_lowdim=False)
PLAIN_SETS = [f"policy.{k}={str(v).lower()}" for k, v in PLAIN_INPUTS.items()]


def tiny_config(**kw) -> PolicyConfig:
    base = dict(
        name="tiny",
        image_size=28,
        patch_size=14,
        vision_width=32,
        vision_layers=1,
        vision_heads=2,
        mask_channels=8,
        d_model=32,
        xattn_heads=2,
        dit_layers=2,
        dit_heads=2,
        wrist_layers=1,
        horizon=8,
        n_action_steps=4,
        num_inference_steps=4,
        **PLAIN_INPUTS,
    )
    return cpu_config(**{**base, **kw})


def fake_stats(cfg: PolicyConfig, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for key, n in (
        ("action", cfg.action_dim),
        ("proprio", cfg.proprio_dim),
        ("tactile", cfg.tactile_dim),
        ("action_delta", cfg.action_dim),
        ("action_site", cfg.chunk_dim),
        ("action_goal_site", cfg.chunk_dim),
        ("goal", cfg.goal_dim),
    ):
        lo = -1 - torch.rand(n, generator=g)
        hi = 1 + torch.rand(n, generator=g)
        out[f"{key}.min"], out[f"{key}.max"] = lo, hi
        out[f"{key}.mean"], out[f"{key}.std"] = (lo + hi) / 2, (hi - lo) / 4
    return out


def make_tiny_policy(**kw) -> SpaceDexPolicy:
    torch.manual_seed(0)
    cfg = tiny_config(**kw)
    policy = SpaceDexPolicy(cfg)
    policy.set_normalization(fake_stats(cfg))
    return policy.eval()


def make_obs(cfg: PolicyConfig, size: int = 32, batch: int | None = None, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    lead = () if batch is None else (batch,)
    if cfg.n_obs_steps > 1:
        lead = (*lead, cfg.n_obs_steps)
    obs = {
        "head_rgb": rng.integers(0, 256, (*lead, 3, size, size, 3), dtype=np.uint8),
        "head_mask": (rng.random((*lead, 3, size, size)) > 0.7).astype(np.uint8),
        "wrist_rgb": rng.integers(0, 256, (*lead, size, size, 3), dtype=np.uint8),
        "tactile": rng.random((*lead, cfg.tactile_dim)).astype(np.float32),
        "proprio": rng.uniform(-1, 1, (*lead, cfg.proprio_dim)).astype(np.float32),
        "view": 1 if batch is None else np.ones(batch, dtype=np.int64),
    }
    if cfg.goal_vector:  # a point 40-60 cm ahead, a few cm across, a one-hot category
        parts = [rng.uniform(0.4, 0.6, (*lead, 7)), np.eye(4)[rng.integers(0, 4, lead)]]
        if cfg.goal_shelf:  # floor, ceiling, bay y limits
            parts.append(np.broadcast_to([0.57, 0.775, -0.43, 0.43], (*lead, 4)))
        goal = np.concatenate(parts, -1)
        obs["goal"] = goal.astype(np.float32)
    return obs


def make_batch(
    cfg: PolicyConfig, b: int = 4, size: int = 32, seed: int = 0
) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    t = cfg.n_obs_steps
    return {
        "head_rgb": torch.randint(0, 256, (b, t, size, size, 3), generator=g, dtype=torch.uint8),
        "head_mask": torch.randint(0, 2, (b, t, size, size), generator=g, dtype=torch.uint8),
        "wrist_rgb": torch.randint(0, 256, (b, t, size, size, 3), generator=g, dtype=torch.uint8),
        "proprio": torch.rand(b, t, cfg.proprio_dim, generator=g) * 2 - 1,
        "tactile": torch.rand(b, t, cfg.tactile_dim, generator=g),
        "view": torch.randint(0, 3, (b,), generator=g),
        "action": torch.rand(b, cfg.horizon, cfg.action_dim, generator=g) * 2 - 1,
        **(
            {"goal": torch.rand(b, t, cfg.goal_dim, generator=g) * 0.2 + 0.4}
            if cfg.goal_vector
            else {}
        ),
    }
