"""What a training run is asked to do, and what may change when it resumes: :class:`TrainConfig`,
the preset families' defaults under it (:func:`build_config`), and the comparison of a run's
``config.json`` with a resume's settings (:func:`resume_differences`: only RESUMABLE_CHANGES may
differ). The loop itself is :mod:`spacedex.train`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from spacedex.config import Config, check_choice, check_range, get_preset
from spacedex.errors import ConfigError
from spacedex.policy.config import PolicyConfig
from spacedex.training_setup import MIXED_PRECISION, comparable_mixed_precision

# Fields that change how long or how fast a run goes, never what it computes.
RESUMABLE_CHANGES = ("max_steps", "epochs", "cache_images_gb", "cache_features_gb", "num_workers",
                     "num_threads")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class TrainConfig(Config):
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)
    lr: float = 1e-4
    weight_decay: float = 1e-4
    batch_size: int = 16
    epochs: int = 120
    max_steps: int = 0  # 0: epochs x steps per epoch; otherwise stop after this many steps
    warmup_steps: int = 2000
    grad_clip: float = 1.0  # 0 disables clipping
    ema: bool = False
    ema_decay: float = 0.9999  # upper bound; the warm-up schedule ramps towards it
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3  # 0 keeps every one
    log_every: int = 50
    seed: int = 0
    num_workers: int = 0
    # "auto": what Accelerate was configured with (`accelerate launch --mixed_precision`, its
    # config file), else "no"; an explicit value the launcher contradicts is refused
    # (spacedex.training_setup). "bf16" autocasts (AMX on recent x86 CPUs, any GPU).
    mixed_precision: str = "auto"
    # Micro-batches of batch_size summed into one optimizer step (Accelerate's accumulate).
    gradient_accumulation_steps: int = 1
    num_threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    # Decode the training images into RAM once when they take at most this many GB (one
    # process's copy); 0 reads them from zarr every step.
    cache_images_gb: float = 4.0
    # With policy.freeze_backbone: encode every frame's images once (policy.feature_cache) and
    # train on the tokens when they take at most this many GB; 0 encodes them every step.
    cache_features_gb: float = 8.0
    # A checkpoint whose weights start a new run (fine-tuning on a grown dataset, e.g. after
    # ``spacedex dagger``); its architecture must match ``policy``. The normaliser is this
    # run's data's. Ignored when the run resumes from its own state.
    init_from: str = ""
    # What the goal vectors are measured from (``data.goals.GOAL_INPUTS``): "exact" (the
    # renderer's mask, exact depth) or "perceived" (the learned segmenter's mask, sensed
    # depth: what the agent measures at run time).
    goal_inputs: str = "exact"
    # The head masks shown in training: "exact" (the renderer's, as stored) or "perceived"
    # (the learned segmenter and tracker along each demo, as the agent is shown them).
    mask_inputs: str = "exact"

    def validate(self) -> None:
        check_range("lr", self.lr, 0.0)
        check_range("weight_decay", self.weight_decay, 0.0)
        for f in ("batch_size", "epochs", "checkpoint_every", "log_every"):
            check_range(f, getattr(self, f), 1)
        check_range("gradient_accumulation_steps", self.gradient_accumulation_steps, 1, 1024)
        for f in ("max_steps", "warmup_steps", "keep_checkpoints", "num_workers", "num_threads"):
            check_range(f, getattr(self, f), 0)
        check_range("grad_clip", self.grad_clip, 0.0)
        check_range("cache_images_gb", self.cache_images_gb, 0.0)
        check_range("cache_features_gb", self.cache_features_gb, 0.0)
        check_range("seed", self.seed, 0, 2**32 - 1)  # numpy's seed range
        check_range("ema_decay", self.ema_decay, 0.0, 1.0)
        check_choice("mixed_precision", self.mixed_precision, list(MIXED_PRECISION))
        check_choice("goal_inputs", self.goal_inputs, ["exact", "perceived"])
        check_choice("mask_inputs", self.mask_inputs, ["exact", "perceived"])


def resume_differences(out: str | Path, resolved: dict[str, Any]) -> list[str]:
    """Fields of the run in ``out`` that a resume with ``resolved`` (a run's config.json
    layout) would change, other than RESUMABLE_CHANGES; [] when it has no run yet."""
    path = Path(out) / "config.json"
    if not path.is_file():
        return []
    old = json.loads(path.read_text())
    diff = []
    for k in sorted(set(old) | set(resolved)):
        if k == "train":
            a, b = old.get(k, {}), resolved.get(k, {})
            diff += [
                f"train.{f}"
                for f in sorted(set(a) | set(b))
                if f not in RESUMABLE_CHANGES and _train_value(a, f) != _train_value(b, f)
            ]
        elif k in RECORDED_ONLY and (k not in old or k not in resolved):
            continue  # a run from before the key was recorded, or a caller that omits it
        elif old.get(k) != resolved.get(k):
            diff.append(k)
    return diff


# Top-level keys of config.json compared only where both sides have them: what the run
# resolved at its start (the precision under its launcher).
RECORDED_ONLY = ("mixed_precision",)
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(TrainConfig)}


def _train_value(train: dict[str, Any], field: str) -> Any:
    """A stored TrainConfig field as it compares: a field added since the run was made takes
    its default (which reproduces the older behaviour), mixed_precision as it resolves."""
    value = train.get(field, _DEFAULTS.get(field))
    return comparable_mixed_precision(value) if field == "mixed_precision" else value


def _check_resume_config(out: Path, resolved: dict[str, Any]) -> None:
    diff = resume_differences(out, resolved)
    if diff:
        raise ConfigError(
            f"{out} holds a run with different settings ({', '.join(diff)}); resume with the same "
            f"command (only {list(RESUMABLE_CHANGES)} may change) or pick a new --out"
        )


# Training defaults of a preset family, under the TrainConfig ones (the paper's). The small
# `cpu` models learn fastest per CPU-second at a larger batch and a higher learning rate
# (docs/policy.md, "The cpu preset's sizes"); 7,000 steps of 64 is the shipped checkpoint's
# run, about 33 min on 2 cores.
FAMILY_DEFAULTS: dict[str, dict[str, Any]] = {
    "cpu": {"lr": 1e-3, "batch_size": 64, "max_steps": 7000, "warmup_steps": 700}
}


def build_config(preset: str, overrides: dict[str, Any], max_steps: int | None) -> TrainConfig:
    family = "cpu" if preset == "cpu" or preset.startswith("cpu_") else preset
    cfg = TrainConfig(policy=get_preset("policy", preset), **FAMILY_DEFAULTS.get(family, {}))
    if overrides:
        cfg = cfg.override(**overrides)
    if max_steps is not None:
        cfg = cfg.override(max_steps=max_steps)
    return cfg
