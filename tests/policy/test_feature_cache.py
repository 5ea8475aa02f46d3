"""A frozen backbone's tokens, encoded once per frame: the policy sees what encoding the images
gives, training on them follows the same losses, and the cache is reused, resumed and checked."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from data_helpers import write_synthetic_dataset  # noqa: E402
from test_train import TINY  # noqa: E402

from spacedex.config import parse_overrides  # noqa: E402
from spacedex.data.sequence import SequenceDataset  # noqa: E402
from spacedex.data.stats import load_stats  # noqa: E402
from spacedex.errors import ConfigError, InputError  # noqa: E402
from spacedex.io import read_jsonl  # noqa: E402
from spacedex.policy import SpaceDexPolicy  # noqa: E402
from spacedex.policy import feature_cache as F  # noqa: E402
from spacedex.train import build_config, train  # noqa: E402

FROZEN = [*TINY, "policy.freeze_backbone=true"]


@pytest.fixture
def data_dir(tmp_path) -> Path:
    return write_synthetic_dataset(tmp_path / "ds", n_episodes=3, length=10)


def _setup(data_dir: Path, over=FROZEN):
    cfg = build_config("cpu", parse_overrides(over), max_steps=3)
    torch.manual_seed(0)
    policy = SpaceDexPolicy(cfg.policy)
    policy.set_normalization(load_stats(data_dir, horizon=cfg.policy.horizon))
    return cfg, policy, SequenceDataset.from_config(data_dir, cfg.policy)


def test_cached_tokens_encode_the_observation_as_the_images_do(data_dir) -> None:
    cfg, policy, ds = _setup(data_dir)
    picks = [0, 7, 12, 25, 29]
    with_images = default_collate([ds[i] for i in picks])
    head, wrist = F.dataset_features(ds, policy.obs_encoder.vision)
    assert head.shape == (len(ds), cfg.policy.n_patches, cfg.policy.vision_width)
    assert head.dtype == F.STORE_DTYPE and wrist.shape == head.shape
    assert len(list((data_dir / F.FEATURES_DIR).glob("*.npz"))) == 3  # one file per episode
    ds.set_features(head, wrist)
    with_tokens = default_collate([ds[i] for i in picks])
    assert "head_rgb" not in with_tokens and "wrist_rgb" not in with_tokens
    assert with_tokens["head_tokens"].shape == (5, 1, cfg.policy.n_patches, cfg.policy.vision_width)
    policy.eval()
    a, b = policy.encode(with_images), policy.encode(with_tokens)
    assert torch.equal(a.bias, b.bias)
    scale = a.tokens.abs().max()
    assert (a.tokens - b.tokens).abs().max() < 1e-2 * scale  # half-precision storage only
    assert (a.tokens - b.tokens).abs().max() > 0  # the tokens, not the images, were used


def test_a_second_pass_reads_the_files_and_other_weights_get_their_own(
    data_dir, monkeypatch
) -> None:
    _, policy, ds = _setup(data_dir)
    vision = policy.obs_encoder.vision
    first = F.dataset_features(ds, vision)
    real = F.encode_frames
    monkeypatch.setattr(F, "encode_frames", lambda *a, **k: pytest.fail("encoded again"))
    again = F.dataset_features(ds, vision)
    assert all(np.array_equal(x, y) for x, y in zip(first, again, strict=True))

    monkeypatch.setattr(F, "encode_frames", real)
    with torch.no_grad():
        vision.head_backbone.embeddings.patch_embeddings.projection.weight.add_(0.1)
    other = F.dataset_features(ds, vision)
    assert not np.array_equal(other[0], first[0])
    assert len(list((data_dir / F.FEATURES_DIR).glob("*.npz"))) == 6


def test_a_damaged_file_is_named_and_a_trained_backbone_is_refused(data_dir) -> None:
    _, policy, ds = _setup(data_dir)
    F.dataset_features(ds, policy.obs_encoder.vision)
    path = sorted((data_dir / F.FEATURES_DIR).glob("*.npz"))[0]
    np.savez(path, head=np.zeros((2, 1, 1), np.float16), wrist=np.zeros((2, 1, 1), np.float16))
    with pytest.raises(InputError, match=path.name):
        F.dataset_features(ds, policy.obs_encoder.vision)
    with pytest.raises(InputError, match="one row per sample"):
        ds.set_features(np.zeros((3, 4, 32), np.float16), np.zeros((3, 4, 32), np.float16))
    _, trained, ds2 = _setup(data_dir, TINY)
    with pytest.raises(ConfigError, match="freeze_backbone"):
        F.dataset_features(ds2, trained.obs_encoder.vision)


def test_a_frozen_backbone_stays_in_eval_mode() -> None:
    from policy_helpers import make_tiny_policy

    policy = make_tiny_policy(freeze_backbone=True).train()
    assert policy.obs_encoder.vision.head_fusion.training
    assert not policy.obs_encoder.vision.head_backbone.training
    assert make_tiny_policy().train().obs_encoder.vision.head_backbone.training


def test_training_on_cached_tokens_follows_training_on_images(tmp_path, data_dir) -> None:
    cached = build_config("cpu", parse_overrides(FROZEN), max_steps=4)
    uncached = build_config("cpu", parse_overrides([*FROZEN, "cache_features_gb=0"]), max_steps=4)
    train(cached, data_dir, tmp_path / "cached", progress=False)
    assert len(list((data_dir / F.FEATURES_DIR).glob("*.npz"))) == 3
    train(uncached, data_dir, tmp_path / "images", progress=False)
    a = [r["loss"] for r in read_jsonl(tmp_path / "cached" / "train_log.jsonl")]
    b = [r["loss"] for r in read_jsonl(tmp_path / "images" / "train_log.jsonl")]
    assert len(a) == len(b) == 4
    assert np.allclose(a, b, rtol=2e-2), (a, b)
