from __future__ import annotations

import json
import multiprocessing as mp
import signal

import numpy as np
import pytest
import torch
from data_helpers import episode_meta, killed_writer, synthetic_episode, write_synthetic_dataset

from spacedex.data import DatasetReader, DatasetWriter, SequenceDataset, load_stats, window_indices
from spacedex.data.schema import STATS_NAME
from spacedex.errors import InputError
from spacedex.policy import cpu_config


def test_round_trip_layout(dataset_dir) -> None:
    r = DatasetReader(dataset_dir)
    assert r.n_episodes == 4 and r.n_frames == 12 + 13 + 14 + 15
    assert list(r.episode_ends) == [12, 25, 39, 54]
    root = json.loads((dataset_dir / "dataset.zarr" / "zarr.json").read_text())
    assert root["attributes"]["schema_version"] == 1
    assert root["attributes"]["image_size"] == 32
    ep = r.episode(1)
    want = synthetic_episode(13, 32, seed=1, view=1)
    for k, v in want.items():
        assert np.array_equal(ep[k], v.astype(ep[k].dtype)), k
    assert r.arrays["head_rgb"].shape == (54, 3, 32, 32, 3)
    assert r.arrays["head_mask"].dtype == np.uint8
    assert r.arrays["timestamp"].dtype == np.float64
    assert r.episodes[2]["perturbation"] == "drop"


def test_resume_appends(dataset_dir) -> None:
    with DatasetWriter(dataset_dir, image_size=32, control_hz=20.0) as w:
        assert w.n_episodes == 4
        w.add_episode(synthetic_episode(5, 32, seed=9), episode_meta(9))
    r = DatasetReader(dataset_dir)
    assert r.n_episodes == 5 and r.n_frames == 59
    assert r.episodes[-1]["seed"] == 9


@pytest.mark.parametrize(
    ("kill_at", "complete"), [("data/head_rgb", 1), ("data/timestamp", 1), ("meta/episode_ends", 2)]
)
def test_killed_writer_leaves_valid_dataset(tmp_path, kill_at, complete) -> None:
    ctx = mp.get_context("spawn")
    proc = ctx.Process(target=killed_writer, args=(str(tmp_path / "ds"), kill_at))
    proc.start()
    proc.join(60)
    assert proc.exitcode == -signal.SIGKILL
    n = 6 if complete == 1 else 13
    r = DatasetReader(tmp_path / "ds")
    assert r.n_episodes == complete and r.n_frames == n  # a partial episode is not visible
    assert len(r.episodes) == complete
    # A stale lock of the killed process does not block resuming.
    with DatasetWriter(tmp_path / "ds", image_size=32, control_hz=20.0) as w:
        assert w.n_episodes == complete
        w.add_episode(synthetic_episode(4, 32, seed=5), episode_meta(5))
    r = DatasetReader(tmp_path / "ds")
    assert r.n_episodes == complete + 1 and r.n_frames == n + 4
    assert r.arrays["action"].shape[0] == n + 4
    assert np.array_equal(r.episode(complete)["action"], synthetic_episode(4, 32, seed=5)["action"])


def test_episode_end_cut_off_after_resize(dataset_dir) -> None:
    import zarr

    # Simulate a kill between resizing meta/episode_ends and writing the new value.
    root = zarr.open_group(str(dataset_dir / "dataset.zarr"), mode="r+")
    root["meta/episode_ends"].resize((5,))
    assert root["meta/episode_ends"][4] == -1
    assert DatasetReader(dataset_dir).n_episodes == 4


def test_writer_validates_arrays(tmp_path) -> None:
    with DatasetWriter(tmp_path / "ds", image_size=32, control_hz=20.0) as w:
        good = synthetic_episode(4, 32, seed=0)
        cases = [
            (dict(good, head_rgb=good["head_rgb"][:, :2]), "head_rgb"),
            (dict(good, wrist_rgb=good["wrist_rgb"].astype(np.float32)), "uint8"),
            (dict(good, action=good["action"][:3]), "3 frames"),
            (dict(good, proprio=np.full((4, 22), np.nan)), "NaN"),
            (dict(good, head_mask=good["head_mask"] * 255), "0/1"),
            ({k: v for k, v in good.items() if k != "tactile"}, "missing \\['tactile'\\]"),
            (dict(good, extra=np.zeros(4)), "unknown \\['extra'\\]"),
        ]
        for frames, msg in cases:
            with pytest.raises(InputError, match=msg):
                w.add_episode(frames, episode_meta(0))
        for meta, msg in [
            ({**episode_meta(0), "category": "blob"}, "category"),
            ({**episode_meta(0), "perturbation": "wobble", "perturbation_step": 1}, "perturbation"),
            ({k: v for k, v in episode_meta(0).items() if k != "seed"}, "missing"),
            ({**episode_meta(0), "layer": 4}, "layer"),
            ({**episode_meta(0), "perturbation": "drop"}, "both"),
        ]:
            with pytest.raises(InputError, match=msg):
                w.add_episode(good, meta)
        assert w.n_episodes == 0  # nothing half-written
    with pytest.raises(InputError, match="image_size"):
        DatasetWriter(tmp_path / "ds", image_size=64, control_hz=20.0)


def test_second_writer_is_refused(dataset_dir) -> None:
    with (
        DatasetWriter(dataset_dir, image_size=32, control_hz=20.0),
        pytest.raises(InputError, match="one writer at a time"),
    ):
        DatasetWriter(dataset_dir, image_size=32, control_hz=20.0)


def test_reader_errors(tmp_path) -> None:
    with pytest.raises(InputError, match="no dataset"):
        DatasetReader(tmp_path)


def test_window_padding_in_one_place() -> None:
    obs, act, pad = window_indices(t=9, start=0, end=10, n_obs=2, horizon=4)
    assert (
        list(obs) == [8, 9] and list(act) == [9, 9, 9, 9] and list(pad) == [False, True, True, True]
    )
    obs, act, pad = window_indices(t=5, start=5, end=10, n_obs=3, horizon=2)
    assert list(obs) == [5, 5, 5] and list(act) == [5, 6] and not pad.any()


def test_sequence_dataset_windows(dataset_dir) -> None:
    ds = SequenceDataset(dataset_dir, horizon=8, n_obs_steps=2, include_failures=True)
    assert len(ds) == 54
    s = ds[11]  # last frame of episode 0
    assert s["head_rgb"].shape == (2, 32, 32, 3) and s["head_rgb"].dtype == torch.uint8
    assert s["head_mask"].shape == (2, 32, 32) and s["wrist_rgb"].shape == (2, 32, 32, 3)
    assert s["proprio"].shape == (2, 22) and s["tactile"].shape == (2, 5)
    assert s["action"].shape == (8, 22) and s["action_is_pad"].sum() == 7
    a = DatasetReader(dataset_dir).episode(0)["action"]
    assert torch.equal(s["action"], torch.from_numpy(np.repeat(a[-1:], 8, 0)))
    first = ds[0]
    assert torch.equal(first["proprio"][0], first["proprio"][1])  # clamped at the start
    # Largest-mask view rule: the synthetic episodes put the target in view i % 3.
    assert list(ds.views) == [0, 1, 2, 0]
    # Every kept episode's samples, in order, are its rows' frames.
    spans = [ds.episode_samples(k) for k in range(len(ds.episode_ids))]
    assert [i for r in spans for i in r] == list(range(len(ds)))
    low = DatasetReader(dataset_dir).low_dim["proprio"]
    for k, samples in enumerate(spans):
        rows = ds.episode_rows(k)
        assert len(rows) == len(samples)
        for f in (0, len(samples) - 1):
            assert np.array_equal(ds[samples[f]]["proprio"][-1].numpy(), low[rows[f]])
    ep = DatasetReader(dataset_dir).episode(0)
    assert torch.equal(first["head_rgb"][1], torch.from_numpy(ep["head_rgb"][0, 0]))
    front = SequenceDataset(dataset_dir, horizon=8, view_rule="front", include_failures=True)
    assert set(front.views) == {1}


def test_cached_images_give_the_same_samples(dataset_dir) -> None:
    """A filter that drops an episode shifts the cache rows; every sample must still match."""
    kw = dict(horizon=8, n_obs_steps=2, include_recovery=False, include_failures=True)
    plain, cached = SequenceDataset(dataset_dir, **kw), SequenceDataset(dataset_dir, **kw)
    cached.cache_images()
    assert list(cached.episode_ids) == [0, 1, 3]
    assert cached.image_nbytes() == len(cached) * 32 * 32 * 7
    for i in range(len(plain)):
        a, b = plain[i], cached[i]
        assert all(torch.equal(a[k], b[k]) for k in a), i


def test_images_cached_at_the_policy_size_reach_the_encoder_unchanged(dataset_dir) -> None:
    from spacedex.policy.vision import resize_images

    plain = SequenceDataset(dataset_dir, horizon=8, include_failures=True)
    small = SequenceDataset(dataset_dir, horizon=8, include_failures=True)
    small.cache_images(rgb_size=20)
    assert small.image_nbytes(20) == len(small) * (32 * 32 + 6 * 20 * 20)
    for i in (0, 13, len(plain) - 1):
        a, b = plain[i], small[i]
        assert b["head_rgb"].shape == (1, 20, 20, 3) and torch.equal(a["head_mask"], b["head_mask"])
        for key in ("head_rgb", "wrist_rgb"):  # the policy's resize of either: the same values
            assert torch.equal(resize_images(a[key], 20), resize_images(b[key], 20)), (i, key)


def test_recovery_and_failure_filters(dataset_dir) -> None:
    assert len(SequenceDataset(dataset_dir, horizon=4)) == 12 + 13 + 14  # failure 3 dropped
    no_rec = SequenceDataset(dataset_dir, horizon=4, include_recovery=False)
    assert len(no_rec) == 12 + 13 and set(no_rec.episode_ids) == {0, 1}
    cfg = cpu_config(include_recovery=False, horizon=4, n_action_steps=4)
    assert len(SequenceDataset.from_config(dataset_dir, cfg)) == 25
    single = SequenceDataset.from_config(dataset_dir, cpu_config(head_view="front"))
    assert set(single.views) == {1}


def test_filter_that_keeps_nothing(tmp_path) -> None:
    d = write_synthetic_dataset(tmp_path / "d", n_episodes=1, recovery=(0,))
    with pytest.raises(InputError, match="no episode"):
        SequenceDataset(d, include_recovery=False)


def test_stats_computed_once_and_refreshed(dataset_dir) -> None:
    stats = load_stats(dataset_dir)
    assert (dataset_dir / STATS_NAME).is_file()
    # Episode 3 is a failure: it does not widen the ranges.
    a = DatasetReader(dataset_dir).low_dim["action"][: 12 + 13 + 14]
    assert torch.allclose(stats["action.min"], torch.from_numpy(a.min(0)))
    assert torch.allclose(stats["action.std"], torch.from_numpy(a.std(0)), atol=1e-6)
    mtime = (dataset_dir / STATS_NAME).stat().st_mtime_ns
    assert torch.equal(load_stats(dataset_dir)["action.max"], stats["action.max"])
    assert (dataset_dir / STATS_NAME).stat().st_mtime_ns == mtime  # cached
    with DatasetWriter(dataset_dir, image_size=32, control_hz=20.0) as w:
        ep = synthetic_episode(3, 32, seed=0)
        ep["action"] = ep["action"] + 10.0
        w.add_episode(ep, episode_meta(0))
    assert load_stats(dataset_dir)["action.max"].min() > 9.0  # grown dataset: recomputed


def test_relative_action_stats_match_the_windows(dataset_dir) -> None:
    """action_delta covers exactly what SequenceDataset windows give a relative-frame policy."""
    horizon = 8
    stats = load_stats(dataset_dir, horizon=horizon)
    ds = SequenceDataset(dataset_dir, horizon=horizon)
    deltas = np.concatenate(
        [(s["action"] - s["proprio"][-1:, :22]).numpy() for s in (ds[i] for i in range(len(ds)))]
    )
    assert torch.allclose(stats["action_delta.min"], torch.from_numpy(deltas.min(0)), atol=1e-5)
    assert torch.allclose(stats["action_delta.max"], torch.from_numpy(deltas.max(0)), atol=1e-5)
    assert torch.allclose(stats["action_delta.mean"], torch.from_numpy(deltas.mean(0)), atol=1e-4)
    # Another horizon recomputes instead of reusing the cached file.
    wider = load_stats(dataset_dir, horizon=2 * horizon)
    assert (wider["action_delta.max"] >= stats["action_delta.max"]).all()


def test_site_action_stats_match_what_a_site_policy_denoises(dataset_dir) -> None:
    """action_site covers exactly the rows a site-frame policy makes of the windows."""
    from spacedex.policy.site_frame import SITE_STEP_DIM, SiteFrame

    horizon = 8
    stats = load_stats(dataset_dir, horizon=horizon)
    ds = SequenceDataset(dataset_dir, horizon=horizon)
    frame = SiteFrame()
    rows = np.concatenate(
        [frame.encode(s["action"].numpy(), s["proprio"][-1].numpy()) for s in (ds[i] for i in range(len(ds)))]
    )  # fmt: skip
    assert stats["action_site.min"].shape == (SITE_STEP_DIM,)
    assert torch.allclose(stats["action_site.min"], torch.from_numpy(rows.min(0)), atol=1e-5)
    assert torch.allclose(stats["action_site.max"], torch.from_numpy(rows.max(0)), atol=1e-5)
    assert torch.allclose(stats["action_site.mean"], torch.from_numpy(rows.mean(0)), atol=1e-4)


def test_an_episode_record_can_name_its_training_view(tmp_path) -> None:
    with DatasetWriter(tmp_path / "d", image_size=32, control_hz=20.0) as w:
        w.add_episode(synthetic_episode(10, 32, seed=0, view=0), episode_meta(0))
        w.add_episode(synthetic_episode(10, 32, seed=1, view=0), {**episode_meta(1), "view": 2})
        with pytest.raises(InputError, match="view=3"):
            w.add_episode(synthetic_episode(10, 32, seed=2), {**episode_meta(2), "view": 3})
    assert list(SequenceDataset(tmp_path / "d", horizon=4).views) == [0, 2]
    front = SequenceDataset(tmp_path / "d", horizon=4, view_rule="front")
    assert set(front.views) == {1}
