"""A tiny policy memorises a handful of windows through the real training loop.

The training loss of diffusion is noisy (random timestep and noise per sample), so the check
uses fixed draws: the loss of the same 4 windows under 8 fixed seeds, before and after.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from test_train import TINY
from torch.utils.data import default_collate

from spacedex.config import parse_overrides
from spacedex.data import SequenceDataset, load_stats
from spacedex.io import read_jsonl
from spacedex.policy import SpaceDexPolicy, load_policy
from spacedex.train import build_config, train

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from data_helpers import write_synthetic_dataset  # noqa: E402

OVERFIT = [
    *TINY,
    "batch_size=4",
    "lr=5e-3",
    # d_model 64 memorises in 300 steps what d_model 32 needs 400+ for (~22x vs ~11x).
    "policy.d_model=64",
    "policy.dit_heads=4",
    "policy.xattn_heads=4",
    "warmup_steps=10",
    "weight_decay=0",
    "checkpoint_every=100000",
    "policy.camera_dropout=0.0",
]


def _fixed_draw_loss(policy: SpaceDexPolicy, batch: dict, seeds: int = 8) -> float:
    policy.eval()
    out = []
    with torch.no_grad():
        for s in range(seeds):
            torch.manual_seed(1000 + s)
            out.append(float(policy.compute_loss(batch)["loss"]))
    return float(np.mean(out))


def _overfit(tmp_path: Path, steps: int) -> tuple[float, float, list[float], dict, Path]:
    data_dir = write_synthetic_dataset(tmp_path / "ds", n_episodes=1, length=4)  # 4 windows
    cfg = build_config("cpu", parse_overrides(OVERFIT), max_steps=steps)
    ds = SequenceDataset.from_config(data_dir, cfg.policy)
    assert len(ds) == 4
    batch = default_collate([ds[i] for i in range(len(ds))])
    torch.manual_seed(cfg.seed)  # the initial weights train() starts from
    init = SpaceDexPolicy(cfg.policy)
    init.set_normalization(load_stats(data_dir))
    before = _fixed_draw_loss(init, batch)
    train(cfg, data_dir, tmp_path / "run", progress=False)
    after = _fixed_draw_loss(load_policy(tmp_path / "run"), batch)
    logged = [r["loss"] for r in read_jsonl(tmp_path / "run" / "train_log.jsonl")]
    return before, after, logged, batch, tmp_path / "run"


def _sampled_error(policy: SpaceDexPolicy, batch: dict, cache_kv: bool = True) -> float:
    """Mean |sampled - demonstrated| chunk error in normalised action units (range [-1, 1])."""
    policy.eval()
    n = policy.normalizer
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        errs = [
            (
                n.normalize("action", policy.sample_actions(batch, g, cache_kv=cache_kv))
                - n.normalize("action", batch["action"])
            )
            .abs()
            .mean()
            for _ in range(2)
        ]
    return float(torch.stack(errs).mean())


def test_overfits_a_handful_of_windows(tmp_path) -> None:
    before, after, logged, batch, run = _overfit(tmp_path, steps=300)
    assert len(logged) == 300
    # Measured (sample prediction): 1.83 -> 0.009 (200x); 10x leaves margin.
    assert after < before / 10, f"fixed-draw loss {before:.3f} -> {after:.3f}: less than 10x"
    assert np.mean(logged[-20:]) < np.mean(logged[:10]) / 5
    # Sampled chunks must reproduce the memorised demonstrations, each from its own
    # observation. Measured 0.035 here; epsilon prediction with "leading" spacing (the old
    # defaults) stays at 0.69 with the same budget; an untrained policy is at ~0.9-1.0.
    policy = load_policy(run)
    err = _sampled_error(policy, batch)
    assert err < 0.1, f"sampled chunks are {err:.3f} (normalised) from the training actions"
    assert abs(_sampled_error(policy, batch, cache_kv=False) - err) < 1e-4


def test_sampling_starts_from_pure_noise() -> None:
    """DDIM's first step is at t = T-1 (pure noise, as sampled); 'leading' started at 45 / 36."""
    from diffusers import DDIMScheduler

    from spacedex.policy import cpu_config

    for steps in (4, 16):
        cfg = cpu_config(num_inference_steps=steps)
        sched = DDIMScheduler.from_config(SpaceDexPolicy.make_scheduler(cfg).config)
        sched.set_timesteps(steps)
        assert int(sched.timesteps[0]) == cfg.num_train_timesteps - 1
        assert len(sched.timesteps) == steps
