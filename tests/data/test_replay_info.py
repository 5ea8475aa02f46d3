"""spacedex replay writes a readable mp4; spacedex dataset-info reports the counts."""

from __future__ import annotations

import json
import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from spacedex.cli import main


def test_replay_writes_a_readable_mp4(dataset_dir, tmp_path, capsys) -> None:
    out = tmp_path / "ep2.mp4"
    assert main(["replay", str(dataset_dir), "--episode", "2", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 14 and summary["fps"] == 20.0
    video = iio.imread(out)
    assert video.shape[0] == 14  # one video frame per stored frame
    h, w = video.shape[1:3]
    assert [h, w] == summary["size_hw"] and w >= 4 * 128 and h % 16 == 0 and w % 16 == 0
    # The cursor moves along the force strip; the views change with the (random) images.
    strip_first, strip_last = video[0, 128:].astype(int), video[-1, 128:].astype(int)
    assert np.abs(strip_first - strip_last).max() > 50
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind


def test_replay_errors_are_one_line(dataset_dir, tmp_path, capsys) -> None:
    assert main(["replay", str(dataset_dir), "--episode", "7", "--out", str(tmp_path / "x.mp4")])
    err = capsys.readouterr().err
    assert "episode 7 out of range; dataset has 4" in err and "Traceback" not in err
    assert main(["replay", str(dataset_dir), "--out", str(tmp_path / "x.gif")]) == 2
    assert ".mp4" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "none")]) == 2
    assert "holds no dataset" in capsys.readouterr().err


def test_dataset_info_json_has_the_counts(dataset_dir, capsys) -> None:
    assert main(["dataset-info", str(dataset_dir), "--json", "--verify"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 4 and info["frames"] == 12 + 13 + 14 + 15
    assert info["successes"] == 3 and info["failures"] == 1
    assert info["recovery_episodes"] == 1 and info["flags"]["perturbation"] == {"drop": 1}
    assert info["flags"]["training"] == 3 and info["flags"]["excluded_failures"] == 1
    assert info["resolution"] == 32 and info["schema_version"] == 1 and info["verified"]
    assert info["by_category"] == {"cuboid": {"episodes": 4, "successes": 3, "recovery": 1}}
    assert {k: v["episodes"] for k, v in info["by_layer"].items()} == {"1": 2, "2": 1, "3": 1}
    assert info["arrays"]["data/head_rgb"]["shape"] == [54, 3, 32, 32, 3]
    assert info["arrays"]["data/head_mask"]["dtype"] == "uint8"
    assert info["robot"]["n_joints"] == 22 and info["episode_length"]["max"] == 15


def test_dataset_info_human_readable(dataset_dir, capsys) -> None:
    assert main(["dataset-info", str(dataset_dir)]) == 0
    out = capsys.readouterr().out
    assert "4 episodes, 54 frames" in out and "data/head_rgb" in out and "by layer" in out


def test_dataset_info_shows_the_collection_settings(dataset_dir, tmp_path, capsys) -> None:
    """The settings shared with spacedex dagger's reader; a damaged file is shown, not raised."""
    from spacedex.errors import InputError
    from spacedex.expert.collect import CONFIG_NAME, read_settings

    d = tmp_path / "d"
    shutil.copytree(dataset_dir, d)
    assert read_settings(d) == {}
    assert main(["dataset-info", str(d), "--json"]) == 0
    assert "settings" not in json.loads(capsys.readouterr().out).get("collection", {})
    (d / CONFIG_NAME).write_text(json.dumps({"sim_overrides": {"shelf_paint": "random"}}))
    assert main(["dataset-info", str(d), "--json"]) == 0
    settings = json.loads(capsys.readouterr().out)["collection"]["settings"]
    assert settings == {"sim_overrides": {"shelf_paint": "random"}}
    (d / CONFIG_NAME).write_text('{"sim_overrides": ')
    assert main(["dataset-info", str(d), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["collection"]["settings"] == "unreadable"
    with pytest.raises(InputError, match=CONFIG_NAME):
        read_settings(d)
