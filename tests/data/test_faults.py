"""Damaged or mismatched datasets: clear errors that name the episode and the key."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import zarr
from data_helpers import episode_meta, synthetic_episode

from spacedex.data import DatasetReader, DatasetWriter, SequenceDataset
from spacedex.data.schema import robot_layout
from spacedex.errors import InputError
from spacedex.policy import cpu_config


def _zarr(d):
    return d / "dataset.zarr"


def _garble(chunk) -> None:
    """Garbage of the chunk's own size: it passes the size check on open, fails to decode."""
    size = chunk.stat().st_size
    chunk.write_bytes((b"\x00garbage" * (size // 8 + 1))[:size])


def test_corrupt_chunk_names_episode_and_key(dataset_dir) -> None:
    # Episode 1 spans frames 12..24; head_rgb chunks hold 8 frames of one view: chunk 2 is
    # frames 16..23, in episode 1 only.
    chunk = _zarr(dataset_dir) / "data" / "head_rgb" / "c" / "2" / "1" / "0" / "0" / "0"
    assert chunk.is_file()
    _garble(chunk)
    r = DatasetReader(dataset_dir)  # opening reads no image chunk
    with pytest.raises(InputError, match=r"episode 1, key 'data/head_rgb'.*corrupt"):
        r.episode(1)
    with pytest.raises(InputError, match=r"episode 1, key 'data/head_rgb'"):
        r.verify()  # by its checksum now, before decoding
    ds = SequenceDataset(r, horizon=4, include_failures=True, view_rule="front")
    with pytest.raises(InputError, match=r"episode 1, key 'data/head_rgb'"):
        ds[18]
    assert ds[0]["head_rgb"].shape == (1, 32, 32, 3)  # other episodes still read


def test_corrupt_low_dim_chunk_names_the_key(dataset_dir) -> None:
    _garble(_zarr(dataset_dir) / "data" / "proprio" / "c" / "0" / "0")
    r = DatasetReader(dataset_dir)
    with pytest.raises(InputError, match=r"episode 0, key 'data/proprio'"):
        r.low_dim  # noqa: B018


def test_truncated_array_names_episode_and_key(dataset_dir) -> None:
    root = zarr.open_group(str(_zarr(dataset_dir)), mode="r+")
    root["data/proprio"].resize((30, 22))  # episode 2 spans frames 25..39
    with pytest.raises(InputError, match=r"'data/proprio' holds 30 frames but episode 2"):
        DatasetReader(dataset_dir)


def test_missing_array_and_missing_record_field(dataset_dir) -> None:
    root = zarr.open_group(str(_zarr(dataset_dir)), mode="r+")
    episodes = list(root.attrs["episodes"])
    del episodes[1]["success"]
    root.attrs["episodes"] = episodes
    with pytest.raises(InputError, match=r"episode 1: .*missing \['success'\]"):
        DatasetReader(dataset_dir)
    shutil.rmtree(_zarr(dataset_dir) / "data" / "tactile")
    with pytest.raises(InputError, match=r"lacks arrays \['tactile'\]"):
        DatasetReader(dataset_dir)


def test_shape_mismatch_names_the_key(dataset_dir) -> None:
    root = zarr.open_group(str(_zarr(dataset_dir)), mode="r+")
    del root["data/wrist_rgb"]
    root.create_array("data/wrist_rgb", shape=(54, 16, 16, 3), dtype=np.uint8)
    with pytest.raises(InputError, match=r"'data/wrist_rgb' stores frames of shape \(16, 16, 3\)"):
        DatasetReader(dataset_dir)


def test_unreadable_root_metadata(dataset_dir) -> None:
    (_zarr(dataset_dir) / "zarr.json").write_text('{"zarr_format": 3, "node_')
    with pytest.raises(InputError, match="cannot be opened"):
        DatasetReader(dataset_dir)


def test_other_resolution_or_robot_is_refused(dataset_dir) -> None:
    with pytest.raises(
        InputError, match="image_size=32; cannot append episodes with image_size=64"
    ):
        DatasetWriter(dataset_dir, image_size=64, control_hz=20.0)
    other = {**robot_layout(), "n_joints": 23, "signature": "0123456789abcdef"}
    with pytest.raises(InputError, match="robot with 22 joints.*23 joints"):
        DatasetWriter(dataset_dir, image_size=32, control_hz=20.0, robot=other)
    with pytest.raises(InputError, match="image_size=32; image_size=64 was asked for"):
        SequenceDataset(dataset_dir, image_size=64)
    assert len(SequenceDataset(dataset_dir, horizon=4, image_size=32)) > 0
    with pytest.raises(InputError, match="22-D proprio/actions.*action_dim=21"):
        SequenceDataset.from_config(
            dataset_dir,
            cpu_config(n_hand=14, action_dim=21, proprio_dim=21, action_frame="relative"),
        )
    # A dataset whose stored robot differs from this build is refused for training too.
    root = zarr.open_group(str(_zarr(dataset_dir)), mode="r+")
    root.attrs["robot"] = other
    with pytest.raises(InputError, match="robot with 23 joints"):
        SequenceDataset(dataset_dir)


def test_robot_signature_is_stored(tmp_path) -> None:
    with DatasetWriter(tmp_path / "d", image_size=32, control_hz=20.0) as w:
        w.add_episode(synthetic_episode(3, 32, seed=0), episode_meta(0))
    attrs = json.loads((_zarr(tmp_path / "d") / "zarr.json").read_text())["attributes"]
    assert attrs["robot"] == robot_layout()
    assert attrs["robot"]["n_joints"] == 22 and attrs["robot"]["tactile"] == "5x4x3"
    assert DatasetReader(tmp_path / "d").robot == robot_layout()
