"""The scripted side grasp lifts a bottle off the bottom layer with real contacts."""

import numpy as np
import pytest

from spacedex.expert.side_grasp import SideGrasp
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv


def test_side_grasp_lifts_a_bottle_by_touch():
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    try:
        obs, info = env.reset(seed=3, options={"layer": 1})
        assert info["category"] == "cylinder"
        policy = SideGrasp()
        policy.reset(env)
        peak = np.zeros(5)
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            peak = np.maximum(peak, obs["tactile"])
            if terminated or truncated:
                break
        assert info["is_success"], info["failure"]
        assert info["goal_lift"] >= env.cfg.success_lift_m
        # The thumb and at least two fingers press the bottle through their taxels.
        assert peak[0] > 0.5 and (peak[1:] > 0.5).sum() >= 2
    finally:
        env.close()


def test_act_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        SideGrasp().act({"proprio": np.zeros(22)})


def test_holding_an_intermediate_goal_is_an_event_not_the_episode_end():
    """A blocker being removed is held (goal_held) without ending the episode or counting as
    the episode's success; only the final goal does that."""
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=190))
    try:
        obs, info = env.reset(seed=3, options={"layer": 1})
        env.set_goal(info["target"], terminate_on_success=False)
        policy = SideGrasp()
        policy.reset(env)
        held_at = None
        while True:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            assert not info["is_success"] and reward == 0.0
            if "goal_held" in info["events"] and held_at is None:
                held_at = info["steps"]
            if terminated or truncated:
                break
        assert held_at is not None, "the bottle was never held"
        assert truncated and not terminated and info["failure"] == "timeout"
    finally:
        env.close()


def test_fruit_plan_comes_down_outside_the_shelf_and_swings_the_thumb():
    from spacedex.expert.side_grasp import FINGERTIP_REACH

    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    try:
        env.reset(seed=8, options={"category": "spherical"})
        policy = SideGrasp()
        plan = policy.plan(env)
        assert plan.family == "low"
        assert [p for p, _ in plan.waypoints] == ["transit", "transit", "enter", "approach"]
        before, out, _, grasp = (w for _, w in plan.waypoints)
        # The hand comes down with its fingertips outside the shelf, then moves in level.
        assert before[0] + FINGERTIP_REACH < env.cfg.shelf_front_x
        assert np.allclose(before, out - [policy.cfg.pre_back, 0.0, 0.0])
        board = env.world.shelf.layer(env.world.scene.objects[env.goal_index].layer).board_top_z
        assert grasp[2] >= board + policy.cfg.low_board_height - 1e-9
        assert plan.hand[0] == policy.cfg.low_thumb_rot
    finally:
        env.close()


def test_wrist_needs_less_height_the_further_it_stays_in_front_of_the_shelf():
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    try:
        front, policy = env.cfg.shelf_front_x, SideGrasp()
        deep, edge, out = (policy._wrist_height(env, front + 0.17 + d) for d in (0.0, -0.04, -0.08))
        assert deep is not None and edge is not None and out is None
        assert edge < deep
    finally:
        env.close()


def test_a_deep_grasp_lifts_only_as_far_as_the_ceiling_allows():
    """Train seed 93: a bottle deep on layer 1, the wrist housing under the board above. The
    full 6 cm lift put the housing into that board; the planned lift stays under it, but not
    under the success lift."""
    env = TieredShelfGraspEnv(SimConfig(image_size=16, render_depth=False))
    try:
        env.reset(seed=93)
        env.set_goal(env.world.scene.subtasks[0])
        policy = SideGrasp()
        plan = policy.plan(env)
        assert env.cfg.success_lift_m < plan.lift < policy.cfg.lift_m
        env.reset(seed=3, options={"layer": 1})  # a shallow grasp: the full lift
        assert policy.plan(env).lift == policy.cfg.lift_m
    finally:
        env.close()


def test_the_arm_leaves_home_by_a_smooth_glide_on_one_ik_branch():
    """The first transit is a minimum-jerk joint glide, clear of the shelf and within the joint
    speed limit; nearby first waypoints give nearby end poses (one IK branch, not a jump)."""
    from spacedex.expert.ik import ArmIK

    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    try:
        obs, _ = env.reset(seed=1)
        policy = SideGrasp()
        plan = policy.plan(env)
        ik = ArmIK(env.world.scene.shelf_variant, env.cfg)
        home = np.asarray(obs["proprio"], float)
        first = plan.waypoints[0][1]
        glides = [
            policy._glide(env, ik, home, first + [0.0, dy, 0.0], plan.rotation)
            for dy in (0.0, 0.03)
        ]
        assert all(g is not None for g in glides)
        (path, end), (other, _) = glides
        assert np.linalg.norm(end - first) < 0.01
        steps = np.abs(np.diff(np.vstack([home, *path]), axis=0)).max(axis=1)
        max_step = policy.cfg.max_joint_speed / env.cfg.control_hz
        assert steps.max() <= max_step * 1.01
        assert steps[0] < 0.1 * max_step and steps[-1] < 0.1 * max_step  # starts and ends slow
        assert min(ik.shelf_distance_at(q) for q in path) >= policy.cfg.glide_clearance
        assert np.abs(path[-1] - other[-1]).max() < 0.3
    finally:
        env.close()


def test_entry_rise_crosses_the_front_higher_then_descends_past_the_lip():
    """Train seed 14: a bottle on the lipped steel shelf, the thumb-down family, whose level
    entry passes the lip by about a millimetre. With a 3 cm rise the plan crosses 3 cm higher,
    comes down once the palm is past the lip, and grasps where the level plan grasps; in the
    simulation the hand then clears the lip by more than 2 cm and still lifts the bottle."""
    from spacedex.expert.side_grasp import (
        HAND_ABOVE_SITE,
        PALM_BEHIND_SITE,
        SideGraspConfig,
        front_gaps,
    )
    from spacedex.sim.shelf import LIP_THICKNESS

    env = TieredShelfGraspEnv(SimConfig(image_size=16, render_depth=False))
    try:
        obs, _ = env.reset(seed=14)
        env.set_goal(env.world.scene.subtasks[0])
        assert env.world.scene.shelf_variant == "steel_lipped"
        level = SideGrasp().plan(env)
        policy = SideGrasp(SideGraspConfig(entry_rise=0.03))
        raised = policy.plan(env)
        phases = [p for p, _ in raised.waypoints]
        assert phases == ["transit", "transit", "enter", "enter", "approach"]
        (_, out), (_, cross), (_, beside), (_, grasp) = raised.waypoints[1:]
        assert np.allclose(beside, level.waypoints[2][1]) and np.allclose(
            grasp, level.waypoints[3][1]
        )
        assert cross[2] == pytest.approx(beside[2] + 0.03) and out[2] == pytest.approx(cross[2])
        assert cross[0] == pytest.approx(
            min(beside[0], env.cfg.shelf_front_x + LIP_THICKNESS + 0.01 + PALM_BEHIND_SITE)
        )
        # The rise never takes the hand's top within half the wrist clearance of the ceiling.
        layer = env.world.shelf.layer(env.world.scene.objects[env.goal_index].layer)
        highest = SideGrasp(SideGraspConfig(entry_rise=0.1)).plan(env).waypoints[2][1]
        room = layer.ceiling_bottom_z - policy.cfg.wrist_clearance / 2 - HAND_ABOVE_SITE
        assert highest[2] == pytest.approx(min(beside[2] + 0.1, room))

        policy.reset(env)
        gap = np.inf
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            if policy.phase in ("glide", "transit", "enter"):
                gap = min(gap, front_gaps(env)[0])
            if terminated or truncated:
                break
        assert info["is_success"], info["failure"]
        assert gap > 0.02
    finally:
        env.close()


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [("glide_clearance", -0.01, "glide_clearance"), ("glide_reach", -1.0, "glide_reach"),
     ("glide_back", (), "glide_back"), ("glide_back", (0.0, -0.06), "glide_back"),
     ("entry_rise", -0.01, "entry_rise"), ("entry_rise", 0.5, "entry_rise")],
)  # fmt: skip
def test_bad_glide_settings_are_refused_by_name(field, value, match):
    from spacedex.errors import ConfigError
    from spacedex.expert.side_grasp import SideGraspConfig

    with pytest.raises(ConfigError, match=match):
        SideGraspConfig(**{field: value})
