"""The Gymnasium environment: spaces, determinism, bad input, outcomes, and Gymnasium's checker."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import spacedex.sim  # noqa: F401  (registers the env id)
from spacedex.errors import InputError
from spacedex.sim.config import SimConfig
from spacedex.sim.env import ENV_ID, TieredShelfGraspEnv
from spacedex.sim.robot import JOINTS

SMALL = SimConfig(image_size=48, max_steps=20)


@pytest.fixture(scope="module")
def env():
    e = TieredShelfGraspEnv(SMALL)
    yield e
    e.close()


def test_registered_and_exposes_model(env):
    e = gym.make(ENV_ID, cfg=SMALL)
    try:
        e.reset(seed=0)
        assert isinstance(e.unwrapped.model, mujoco.MjModel)
        assert isinstance(e.unwrapped.data, mujoco.MjData)
    finally:
        e.close()


def test_observation_matches_space(env):
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    assert obs["head_rgb"].shape == (3, 48, 48, 3)
    assert obs["wrist_rgb"].shape == (48, 48, 3)
    assert obs["tactile_raw"].shape == (60,) and obs["tactile"].shape == (5,)
    assert obs["proprio"].shape == (22,) and obs["qvel"].shape == (22,)
    assert info["target"] in obs["instruction"]
    assert env.action_space.shape == (22,)


def test_same_seed_same_observation(env):
    a, _ = env.reset(seed=11)
    action = env.action_space.sample() * 0 + a["proprio"]
    a1 = env.step(action)[0]
    b, _ = env.reset(seed=11)
    b1 = env.step(action)[0]
    for key in ("head_rgb", "wrist_rgb", "proprio", "tactile_raw", "head_seg"):
        np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a1[key], b1[key])
    assert a["instruction"] == b["instruction"]


def test_target_mask_is_the_target(env):
    obs, info = env.reset(seed=2)
    vis = env.target_visibility()
    assert set(vis) == {"left", "front", "right"}
    assert max(vis.values()) > 0.0
    best = max(vis, key=vis.get)
    view = ["left", "front", "right"].index(best)
    assert obs["head_mask"][view].sum() > 0
    assert np.all((obs["head_seg"][view] == 0) == (obs["head_mask"][view] == 1))


@pytest.mark.parametrize(
    "options, match",
    [
        ({"split": "validation"}, "split"),
        ({"layer": 4}, "layer"),
        ({"target": "no such thing"}, "no such thing"),
        ({"colour": "red"}, "unknown reset option"),
    ],
)
def test_bad_reset_options_raise_clear_errors(env, options, match):
    with pytest.raises(InputError, match=match):
        env.reset(seed=0, options=options)


def test_bad_actions_raise_clear_errors(env):
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"shape \(22,\)"):
        env.step(np.zeros(21))
    bad = np.zeros(len(JOINTS))
    bad[3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        env.step(bad)


def test_reset_picks_layer_and_category(env):
    for layer in (1, 2, 3):
        _, info = env.reset(seed=3, options={"layer": layer, "category": "cylinder"})
        assert info["layer"] == layer and info["category"] == "cylinder"


def test_timeout_is_truncation(env):
    obs, _ = env.reset(seed=4)
    hold = obs["proprio"]
    for _ in range(SMALL.max_steps):
        obs, reward, terminated, truncated, info = env.step(hold)
    assert truncated and not terminated
    assert info["failure"] == "timeout" and not info["is_success"]


def test_each_blocker_adds_its_own_step_budget():
    env = TieredShelfGraspEnv(SimConfig(image_size=16, render_depth=False, max_steps=4,
                                        steps_per_blocker=3))  # fmt: skip
    try:
        for seed, n_blockers in ((0, 1), (1, 0)):  # train scene 0 is blocked, 1 is not
            obs, info = env.reset(seed=seed)
            assert len(info["blockers"]) == n_blockers
            budget = 4 + 3 * n_blockers
            for step in range(1, budget + 1):
                obs, _, terminated, truncated, info = env.step(obs["proprio"])
                assert info["max_steps"] == budget
                assert truncated == (step == budget) and not terminated
    finally:
        env.close()


def test_objects_rest_on_their_boards_after_reset(env):
    env.reset(seed=8)
    d, w = env.data, env.world
    stacked = {b for b, relation, _ in w.scene.blockers if relation == "on_top_of"}
    for obj, body in zip(w.scene.objects, w.object_body_ids, strict=True):
        if obj.body in stacked:
            continue
        board = w.shelf.layer(obj.layer).board_top_z
        assert np.linalg.norm(d.cvel[body]) < 0.05
        assert d.xipos[body][2] > board


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    e = TieredShelfGraspEnv(SMALL)
    try:
        check_env(e, skip_render_check=True)
    finally:
        e.close()


def test_scene_truth_matches_the_scene(env):
    _, info = env.reset(seed=1, options={"layer": 2})
    truth = env.scene_truth()
    scene = env.world.scene
    assert [o.name for o in truth.objects] == [o.name for o in scene.objects]
    assert {r.blocker for r in truth.relations} == {
        next(o.name for o in scene.objects if o.body == b) for b, _, _ in scene.blockers
    }
    for view, vt in truth.views.items():
        visible = int((vt.seg == 0).sum())
        assert visible <= vt.unoccluded_pixels[scene.objects[0].name] + 1
        assert info["target_visibility"][view] == pytest.approx(
            visible / max(vt.unoccluded_pixels[scene.objects[0].name], 1)
        )


def test_driving_the_hand_into_a_board_is_a_shelf_collision(env):
    from spacedex.expert.ik import ArmIK

    obs, info = env.reset(seed=1, options={"layer": 2})
    board = env.world.shelf.layer(2).board_top_z
    # Joint targets that put the grasp site 3 cm inside board 2: the position servos push hard.
    ik = ArmIK(None, env.cfg)
    fingers_forward = np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).astype(float)
    q = ik.solve(
        obs["proprio"], np.array([0.5, 0.0, board - 0.03]), fingers_forward, iterations=300
    ).q
    for _ in range(SMALL.max_steps):
        obs, _, terminated, truncated, info = env.step(q.astype(np.float32))
        if terminated or truncated:
            break
    assert terminated and info["failure"] == "shelf_collision"
    assert info["shelf_contact_force"] > env.cfg.collision_force_n
    # The strongest contact names what hit what: a robot body and a shelf part. (The jump to
    # the far target swings the fingers up into the shelf's top before the palm nears board 2.)
    body, part = info["shelf_contact"]
    m = env.model
    robot_bodies = {m.body(int(m.geom_bodyid[g])).name for g in env.world.robot.geoms}
    assert body in robot_bodies
    assert "shelf/" + part in {m.geom(int(g)).name for g in env.world.shelf_geoms}


def test_an_object_falling_off_its_board_is_knocked_off(env):
    obs, info = env.reset(seed=3)
    w, d = env.world, env.data
    assert len(w.object_bodies) > 1
    # Move a distractor in front of the shelf, in mid-air: it falls to the floor.
    from spacedex.sim.objects import object_qpos_address

    adr = object_qpos_address(env.model, w.object_bodies[1])
    d.qpos[adr : adr + 3] = (env.cfg.shelf_front_x - 0.3, 0.5, 1.2)
    d.qvel[:] = 0
    mujoco.mj_forward(env.model, d)
    for _ in range(20):
        obs, _, terminated, truncated, info = env.step(obs["proprio"])
        if terminated:
            break
    assert terminated and info["failure"] == "knocked_off"


def test_simulator_blow_up_ends_the_episode_without_crashing(env):
    obs, _ = env.reset(seed=5)
    before = env.data.qpos.copy()
    env.data.qvel[:] = 1e12  # a state no integrator survives
    obs, _, terminated, truncated, info = env.step(obs["proprio"])
    assert terminated and info["failure"] == "instability"
    assert np.all(np.isfinite(env.data.qpos))
    assert env.observation_space.contains(obs)
    np.testing.assert_allclose(env.data.qpos, before, atol=1e-9)


def test_restoring_a_snapshot_replays_the_same_trajectory(env):
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    q = obs["proprio"].astype(np.float64)
    actions = [q + rng.normal(0.0, 0.05, q.shape) for _ in range(6)]
    for a in actions[:2]:
        env.step(a)
    snap = env.snapshot()
    first = [env.step(a) for a in actions[2:]]
    env.restore(snap)
    again = [env.step(a) for a in actions[2:]]
    for (o1, *_r1, i1), (o2, *_r2, i2) in zip(first, again, strict=True):
        np.testing.assert_array_equal(o1["proprio"], o2["proprio"])
        np.testing.assert_array_equal(o1["tactile"], o2["tactile"])  # noise draws replayed too
        assert i1["steps"] == i2["steps"]
        assert i1["shelf_contact_force"] == i2["shelf_contact_force"]
    assert again[-1][-1]["steps"] == 6


def test_a_snapshot_of_another_scene_is_refused(env):
    env.reset(seed=2)
    snap = env.snapshot()
    env.reset(seed=3)
    with pytest.raises(InputError, match="another scene"):
        env.restore(snap)
