"""The `spacedex` command: world info as data, rendering to disk, clear one-line errors."""

import json

import pytest

from spacedex.cli import main


def test_info_json_reports_the_world(capsys):
    assert main(["info", "--json", "--image-size", "32"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["robot"]["arm_dof"] == 7 and info["robot"]["hand_dof"] == 15
    assert len(info["robot"]["joints"]) == 22
    assert info["physics_dt_s"] <= 0.002 and info["control_hz"] > 0
    assert set(info["cameras"]) == {"left", "front", "right", "wrist"}
    assert all(c["fovy_deg"] == 90.0 for c in info["cameras"].values())
    assert info["tactile"]["raw_dim"] == 60 and info["tactile"]["reduced_dim"] == 5
    assert sum(info["objects"]["train"].values()) >= 50
    assert sum(info["objects"]["unseen"].values()) >= 30
    assert len(info["shelves"]) == 4
    for shelf in info["shelves"].values():
        tops = sorted(shelf["measured"]["board_tops_m"].values())
        assert tops == [0.3, 0.55, 0.8]


def test_render_writes_every_camera(tmp_path, capsys):
    assert main(["render", "--seed", "2", "--out", str(tmp_path), "--image-size", "32"]) == 0
    for cam in ("left", "front", "right", "wrist"):
        assert (tmp_path / f"{cam}_rgb.png").stat().st_size > 0
        assert (tmp_path / f"{cam}_seg.png").stat().st_size > 0
    assert (tmp_path / "contact_sheet.png").stat().st_size > 0
    scene = json.loads((tmp_path / "scene.json").read_text())
    assert scene["seed"] == 2 and set(scene["target_visibility"]) == {"left", "front", "right"}


def test_bad_preset_is_one_clear_line(capsys):
    assert main(["info", "--preset", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown sim preset 'nope'" in err and "cpu" in err and "Traceback" not in err


def test_bad_override_names_valid_keys(capsys):
    assert main(["info", "--set", "image_sise=64"]) == 2
    assert "image_size" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("setting", "named"),
    [
        ("shelf_gaurd=true", ("shelf_gaurd", "shelf_guard")),  # unknown field, the valid one named
        ("hold_lift_m=0.5", ("hold_lift_m", "0.5")),  # out of range, the value named
    ],
)
def test_demo_refuses_a_bad_agent_setting_before_it_builds_a_scene(
    capsys, tmp_path, setting, named
):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--agent-set", setting]) == 2
    err = capsys.readouterr().err
    assert all(word in err for word in named)
    assert not out.exists()
