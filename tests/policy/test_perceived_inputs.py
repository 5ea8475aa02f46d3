"""Training on what the agent perceives: the learned segmenter and tracker's masks along each
demo (perception.dataset_masks), cached per episode, and shown to the samples in place of the
stored ones."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.data.sequence import SequenceDataset
from spacedex.errors import ConfigError, InputError
from spacedex.perception import dataset_masks as M


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.astype(bool), b.astype(bool)
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_perceived_masks_follow_each_demo_and_are_cached(demos, monkeypatch) -> None:
    ds = SequenceDataset(demos, horizon=4, include_failures=True)
    masks = M.perceived_masks(ds)
    size = ds.reader.image_size
    assert masks.shape == (len(ds), size, size) and masks.dtype == np.uint8
    assert set(np.unique(masks)) <= {0, 1}
    for k in range(len(ds.episode_ids)):
        first = ds.episode_samples(k)[0]
        stored = ds[first]["head_mask"].numpy()[0]
        assert _iou(masks[first], stored) > 0.5  # the segmenter found the stored object
    assert len(list((demos / M.MASKS_DIR).glob("*.npy"))) == len(ds.episode_ids)
    monkeypatch.setattr(M, "track_episode", lambda *a: pytest.fail("tracked a cached episode"))
    np.testing.assert_array_equal(M.perceived_masks(ds), masks)


@pytest.mark.parametrize("cached", [False, True])
def test_samples_show_the_masks_they_are_given(demos, cached) -> None:
    ds = SequenceDataset(demos, horizon=4, include_failures=True)
    size = ds.reader.image_size
    rng = np.random.default_rng(0)
    masks = (rng.random((len(ds), size, size)) > 0.5).astype(np.uint8)
    if cached:
        ds.cache_images()
    ds.set_masks(masks)
    for i in (0, len(ds) // 2, len(ds) - 1):
        np.testing.assert_array_equal(ds[i]["head_mask"].numpy()[-1], masks[i])
    with pytest.raises(InputError, match="one per sample"):
        ds.set_masks(masks[:-1])


def test_training_on_perceived_inputs_tracks_and_measures_them(demos, tmp_path) -> None:
    from spacedex.config import parse_overrides
    from spacedex.data.goals import GOALS_NAME
    from spacedex.policy import load_policy
    from spacedex.train import build_config, train

    sizes = dict(image_size=28, vision_width=32, vision_layers=1, vision_heads=2, mask_channels=8,
                 d_model=32, xattn_heads=2, dit_layers=1, dit_heads=2, wrist_layers=1, horizon=8,
                 n_action_steps=4, num_inference_steps=2, include_failures="true")  # fmt: skip
    sets = [f"policy.{k}={v}" for k, v in sizes.items()]
    sets += ["batch_size=4", "num_threads=1", "goal_inputs=perceived", "mask_inputs=perceived"]
    cfg = build_config("cpu", parse_overrides(sets), max_steps=2)
    train(cfg, demos, tmp_path / "run", progress=False)
    assert load_policy(tmp_path / "run").cfg.goal_vector
    assert any(k.endswith("/perceived") for k in (demos / GOALS_NAME).read_text().split('"'))
    assert list((demos / M.MASKS_DIR).glob("*.npy"))
    with pytest.raises(ConfigError, match="mask_inputs=.sam. is not valid"):
        build_config("cpu", parse_overrides(["mask_inputs=sam"]), max_steps=2)
