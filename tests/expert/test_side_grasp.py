"""The scripted side grasp lifts a bottle off the bottom layer with real contacts."""

import mujoco
import numpy as np
import pytest

from spacedex.expert.side_grasp import SideGrasp, lying_half_extents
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
    env = TieredShelfGraspEnv(
        SimConfig(image_size=32, render_depth=False, max_steps=190), subtask_success=True
    )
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


def _quat_about(axis: str, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0], q["xyz".index(axis) + 1] = np.cos(angle / 2), np.sin(angle / 2)
    return q


def test_lying_extents_are_none_upright_and_the_bounds_of_a_toppled_body():
    from types import SimpleNamespace

    bottle = SimpleNamespace(category="cylinder", extents=(0.06, 0.06, 0.14))
    box = SimpleNamespace(category="cuboid", extents=(0.04, 0.08, 0.12))
    apple = SimpleNamespace(category="spherical", extents=(0.07, 0.07, 0.07))

    def rot(axis, angle):
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, _quat_about(axis, angle))
        return m.reshape(3, 3)

    assert lying_half_extents(bottle, rot("x", np.radians(25))) is None  # still standing
    assert lying_half_extents(apple, rot("x", np.pi / 2)) is None  # round: no way up
    # On its side along x, and rolled about its own axis: a cylinder's bounds do not change.
    along_x = (0.07, 0.03, 0.03)
    assert np.allclose(lying_half_extents(bottle, rot("y", np.pi / 2)), along_x)
    rolled = rot("y", np.pi / 2) @ rot("z", 0.7)
    assert np.allclose(lying_half_extents(bottle, rolled), along_x)
    # A box on its side: its 8 cm side now stands up.
    assert np.allclose(lying_half_extents(box, rot("x", np.pi / 2)), (0.02, 0.06, 0.04))


def test_a_toppled_narrow_bottle_is_grasped_as_it_lies():
    """Scene seed 8, layer 1: a 5.5 cm bottle knocked over onto its side, along x (as a removal
    may leave it). Planned as upright (a 12 cm bottle), the thumb-up palm closed above it and
    timed out; planned as it lies, it is low, so the thumb-down family lifts it. Its lift
    counts from where it lies, not from where it stood before it fell."""
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    try:
        obs, info = env.reset(seed=8, options={"category": "cylinder", "layer": 1})
        m, d = env.model, env.data
        name, body = env.world.object_bodies[0], env.world.object_body_ids[0]
        target = env.world.scene.objects[0]
        adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/joint")]
        board = env.world.shelf.layer(target.layer).board_top_z
        d.qpos[adr + 2] += board + target.extents[0] / 2 + 0.002 - d.xipos[body][2]
        d.qpos[adr + 3 : adr + 7] = _quat_about("y", np.pi / 2)
        mujoco.mj_forward(m, d)  # it falls onto its side while the robot is put home
        env.put_robot_home()  # as after a real removal: a new demo, counted from here
        assert abs(d.xmat[body].reshape(3, 3)[2, 2]) < 0.1
        policy = SideGrasp()
        policy.reset(env)
        obs, _, _, _, info = env.step(policy.act(env.observe()))
        assert abs(info["goal_lift"]) < 0.005
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            if terminated or truncated:
                break
        assert policy.family == "low"
        assert info["is_success"], info["failure"]
    finally:
        env.close()
