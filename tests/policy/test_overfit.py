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


def test_overfits_a_handful_of_windows(tmp_path) -> None:
    before, after, logged, _, _ = _overfit(tmp_path, steps=300)
    assert len(logged) == 300
    # Measured: 2.12 -> 0.098 (22x) on CPU; 10x leaves margin for other CPUs' rounding.
    assert after < before / 10, f"fixed-draw loss {before:.3f} -> {after:.3f}: less than 10x"
    assert np.mean(logged[-20:]) < np.mean(logged[:10]) / 5
