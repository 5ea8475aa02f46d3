"""Pick a policy by preset name or checkpoint path (LeRobot-style factory)."""

from __future__ import annotations

import os
from pathlib import Path

from spacedex.config import get_preset
from spacedex.policy.config import PolicyConfig
from spacedex.policy.policy import SpaceDexPolicy


def make_policy(cfg: PolicyConfig | str, **overrides) -> SpaceDexPolicy:
    """Build a fresh policy from a config or a preset name ("cpu", "paper", "cpu_no_tactile"...)."""
    if isinstance(cfg, str):
        cfg = get_preset("policy", cfg)
    if overrides:
        cfg = cfg.override(**overrides)
    return SpaceDexPolicy(cfg)


def load_policy(path: str | os.PathLike, map_location: str = "cpu", **overrides) -> SpaceDexPolicy:
    """Load a checkpoint directory (a training run's OUT/latest, or any save_pretrained dir).

    A training output directory is accepted too and resolves to its ``latest`` checkpoint.
    """
    path = Path(path)
    if (path / "latest").is_dir() and not (path / "model.safetensors").is_file():
        path = path / "latest"
    return SpaceDexPolicy.from_pretrained(path, map_location=map_location, **overrides)
