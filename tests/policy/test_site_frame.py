"""The "site" action frame: forward kinematics matches the simulator, encode/decode round-trip
a demonstrated chunk, and the decoded joints put the hand where the rows say."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.expert.collect import start_first_subtask
from spacedex.expert.side_grasp import SideGrasp
from spacedex.policy.site_frame import SITE_STEP_DIM, SiteFrame, rotation_from_columns
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv


@pytest.fixture(scope="module")
def run():
    """The expert's first 40 commands on scene 0, and the joints measured before each."""
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    obs = start_first_subtask(env, 0, "train")
    expert = SideGrasp()
    expert.reset(env)
    proprio, actions, sites = [], [], []
    u = env.unwrapped
    for _ in range(40):
        proprio.append(obs["proprio"].copy())
        actions.append(expert.act(obs).copy())
        obs, *_ = env.step(actions[-1])
        sites.append(u.data.site_xpos[u.world.robot.grasp_site].copy())
    yield env, np.array(proprio), np.array(actions), np.array(sites)
    env.close()


def test_forward_kinematics_is_the_simulators(run) -> None:
    env, proprio, _, _ = run
    u = env.unwrapped
    q = u.data.qpos[u.world.robot.qpos].copy()
    pos, rot = SiteFrame(u.cfg).poses(q)
    np.testing.assert_allclose(pos, u.data.site_xpos[u.world.robot.grasp_site], atol=2e-3)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)


def test_encode_decode_round_trip(run) -> None:
    env, proprio, actions, _ = run
    frame = SiteFrame(env.unwrapped.cfg, env.unwrapped.world.scene.shelf_variant)
    rows = frame.encode(actions[8:40], proprio[8])
    assert rows.shape == (32, SITE_STEP_DIM) and rows.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(rows[:, 3:6], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose((rows[:, 3:6] * rows[:, 6:9]).sum(1), 0.0, atol=1e-5)
    # Decoded from the expert's command at step 7, the chunk follows the expert's own hand path
    # to within a few millimetres (IK is not unique; the hand pose is what the rows fix).
    joints = frame.decode(rows, proprio[8], start=actions[7])
    assert joints.shape == (32, 22)
    want, _ = frame.poses(actions[8:40])
    got, _ = frame.poses(joints)
    assert np.abs(got - want).max() < 5e-3
    np.testing.assert_allclose(joints[:, 7:], actions[8:40, 7:], atol=1e-5)


def test_an_explicit_origin_shifts_only_positions(run) -> None:
    env, proprio, actions, _ = run
    frame = SiteFrame(env.unwrapped.cfg)
    origin = np.array([0.5, 0.0, 0.8])
    a = frame.encode(actions[:4], proprio[0])
    b = frame.encode(actions[:4], proprio[0], origin)
    site_now, _ = frame.poses(proprio[0])
    np.testing.assert_allclose(b[:, :3], a[:, :3] + (site_now - origin), atol=1e-6)
    np.testing.assert_allclose(b[:, 3:], a[:, 3:])


def test_rotation_from_noisy_columns_is_a_rotation() -> None:
    rng = np.random.default_rng(0)
    r = rotation_from_columns(rng.normal(size=6))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_frame_sizes_are_the_robots() -> None:
    from spacedex.policy import site_frame
    from spacedex.sim import robot

    assert (site_frame.N_ARM, site_frame.N_HAND) == (robot.N_ARM, robot.N_HAND)
