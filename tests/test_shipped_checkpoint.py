"""The checkpoint ``make demo`` runs: it loads, matches the cpu preset, and produces chunks; the
slow test replays the demo scene at several sampling seeds and expects the successes its model
card records."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spacedex.demo import DEMO_TRIAL, SHIPPED_CHECKPOINT, run_demo_seeds
from spacedex.evaluation.seeds import SEED_SETS, trial_spec
from spacedex.policy import load_policy
from spacedex.policy.config import cpu_config
from spacedex.sim.robot import JOINTS

RECORDED = SHIPPED_CHECKPOINT / "demo_outcome.json"
# Shape fields: a checkpoint that differs here is not the cpu preset.
SHAPE_FIELDS = (
    "action_dim", "proprio_dim", "tactile_dim", "horizon", "image_size", "patch_size",
    "vision_width", "vision_layers", "d_model", "dit_layers", "wrist_layers", "mask_channels",
)  # fmt: skip


@pytest.fixture(scope="module")
def shipped():
    return load_policy(SHIPPED_CHECKPOINT)


def test_shipped_checkpoint_is_the_cpu_preset_with_a_model_card(shipped) -> None:
    preset = cpu_config()
    for field in SHAPE_FIELDS:
        assert getattr(shipped.cfg, field) == getattr(preset, field), field
    # Grasp-site chunks from the goal point it is told (docs/policy.md, "The goal as numbers").
    assert shipped.cfg.action_frame == "site" and shipped.cfg.goal_vector
    assert bool(shipped.normalizer.fitted)
    card = (SHIPPED_CHECKPOINT / "README.md").read_text()
    for needed in ("spacedex train", "## Evaluation", "Wall time", "demo_outcome.json"):
        assert needed in card


def test_shipped_checkpoint_produces_a_chunk_the_arm_can_follow(shipped) -> None:
    from spacedex.data.goals import measure_goal
    from spacedex.policy.site_frame import SiteFrame
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    unseen = SEED_SETS["unseen-100"]
    spec = trial_spec(unseen.split, unseen.base, DEMO_TRIAL)
    env = TieredShelfGraspEnv(SimConfig(image_size=64, render_depth=False))
    try:
        obs, _ = env.reset(seed=spec.scene_seed, options=spec.reset_options())
        obs = {**obs, "view": 1, "goal": measure_goal(env, 1, 64)}
        chunk = shipped.predict_chunk(obs, seed=0)
        again = shipped.predict_chunk(obs, seed=0)
    finally:
        env.close()
    assert chunk.shape == (shipped.cfg.horizon, len(JOINTS)) and np.isfinite(chunk).all()
    assert np.array_equal(chunk, again)
    # Decoded by the expert's IK recipe: the arm moves at most its rate limit per step, from
    # the joints it stands at; the hand stays within its demonstrated range of the joints.
    arm = np.vstack([obs["proprio"][None, :7], chunk[:, :7]])
    assert np.abs(np.diff(arm, axis=0)).max() <= SiteFrame().max_step + 1e-5
    hand = chunk[:, 7:] - obs["proprio"][None, 7:]
    stats = shipped.normalizer.stats()
    assert (hand >= stats["action.min"].numpy()[9:] - 1e-4).all()
    assert (hand <= stats["action.max"].numpy()[9:] + 1e-4).all()


def test_the_shipped_baseline_is_the_dexgraspvla_variant_of_the_cpu_preset() -> None:
    from spacedex.checkpoints import shipped_checkpoint
    from spacedex.policy.config import ABLATIONS

    path = shipped_checkpoint("dexgraspvla-cpu")
    baseline = load_policy(path)
    preset = cpu_config()
    for field in SHAPE_FIELDS:
        if field not in ABLATIONS["dexgraspvla"]:
            assert getattr(baseline.cfg, field) == getattr(preset, field), field
    for field, value in ABLATIONS["dexgraspvla"].items():
        assert getattr(baseline.cfg, field) == value, field
    assert baseline.cfg.goal_vector and baseline.cfg.action_frame == "site"
    assert json.loads((path / "agent.json").read_text()) == {
        "hold_lift_m": 0.045,
        "shelf_guard": True,
    }


@pytest.mark.slow
def test_demo_scene_is_solved_at_most_sampling_seeds(tmp_path) -> None:
    # One sampling seed's outcome hangs on the machine's last float bits (a different CPU's
    # kernels flip which seed fails), so the model card records several seeds and the test asks
    # for its lower bound of successes, with the plan and the files exactly as recorded.
    recorded = json.loads(RECORDED.read_text())
    seeds = [int(k) for k in recorded["policy_seeds"]]
    sweep = run_demo_seeds(tmp_path, seeds, progress=False)  # the mp4 for the first seed only
    summaries = [json.loads((tmp_path / f"seed_{k}" / "summary.json").read_text()) for k in seeds]
    for summary in summaries:
        assert summary["plan"] == recorded["plan"]
        assert summary["success"] == (summary["failure"] is None)
    assert sweep["successes"] >= recorded["min_successes"], sweep["seed_outcomes"]
    first = tmp_path / f"seed_{seeds[0]}"
    assert (first / "demo.mp4").stat().st_size > 10_000
    assert (first / "plan_overlay.png").is_file()
    assert not (tmp_path / f"seed_{seeds[1]}" / "demo.mp4").exists()
