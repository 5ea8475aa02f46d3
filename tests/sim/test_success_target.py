"""The evaluator's side of the env, through the real physics: success is the scene target's
whatever ``set_goal`` says, a foreign object lifted and held is ``wrong_object``, a blocker lifted
and held is a removal (``blockers_cleared`` records where it went), and ``effort`` holds the
servos' forces. The scripted expert (privileged) drives the grasps."""

import dataclasses

import mujoco
import numpy as np
import pytest

from spacedex.expert.side_grasp import SideGrasp
from spacedex.sim.config import SimConfig
from spacedex.sim.env import FAILURES, TieredShelfGraspEnv
from spacedex.sim.objects import get_object, object_qpos_address
from spacedex.sim.robot import home_qpos
from spacedex.sim.scene import _half_footprint, approach_region, sample_scene
from spacedex.sim.shelf import get_variant, shelf_layout

CFG = SimConfig(image_size=16, render_depth=False, render_segmentation=False, max_steps=200)
HOLD = CFG.success_hold_s - 1e-9
# Train scene 3 on layer 1: a wide red bottle the expert lifts and holds at step 132, unblocked.
GRASP_SCENE = {"seed": 3, "options": {"layer": 1}}
BLOCKED_SEED = 2  # train: a large brown cube beside a milk carton, held by the expert at step 152


@pytest.fixture(scope="module")
def env():
    e = TieredShelfGraspEnv(CFG, lazy_images=True)
    yield e
    e.close()


@pytest.fixture(scope="module")
def collection_env():
    e = TieredShelfGraspEnv(CFG, lazy_images=True, subtask_success=True)
    yield e
    e.close()


def _expert_run(env, obs, *, until_goal_held=False, after_reset=None):
    """Step the expert until the episode ends (or the goal is first held); the actions and the
    last step's (terminated, truncated, info, observation)."""
    policy = SideGrasp()
    policy.reset(env)
    if after_reset is not None:
        after_reset()
    actions = []
    for _ in range(CFG.max_steps):
        actions.append(policy.act(obs))
        obs, reward, terminated, truncated, info = env.step(actions[-1])
        assert reward == float(info["is_success"])
        if terminated or truncated or (until_goal_held and "goal_held" in info["events"]):
            break
    return actions, (terminated, truncated, info, obs)


def test_success_is_the_targets_whatever_the_goal_is(env, collection_env):
    """The expert plans the target's grasp, then the goal is switched to a distractor on another
    layer: the target's hold still ends the episode as a success, while the goal diagnostics
    follow the distractor. An env made for collection keeps judging the goal instead."""
    obs, info = env.reset(**GRASP_SCENE)
    target, other = info["target"], env.world.scene.objects[1].name
    assert info["blockers"] == [] and info["blockers_cleared"] == {}
    assert np.abs(obs["effort"]).max() < 1e-3  # at home, at rest, gravity compensated
    actions, (terminated, _, info, obs) = _expert_run(
        env, obs, after_reset=lambda: env.set_goal(other)
    )
    assert terminated and info["is_success"] and info["failure"] is None
    assert info["target"] == target and info["goal"] == other
    assert info["target_held_s"] >= HOLD and info["target_lift"] >= CFG.success_lift_m
    assert abs(info["goal_lift"]) < 0.005 and info["goal_held_s"] == 0.0  # the untouched cube
    # Holding the bottle, the shoulder pitch servo carries its weight (the robot's own is
    # compensated) and the fingers squeeze it: effort is what a real arm's torques would show.
    m, d = env.model, env.data
    shoulder = d.xanchor[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "arm_j2")]
    arm = d.xipos[env.world.object_body_ids[0]][0] - shoulder[0]
    weight = get_object(env.world.scene.target).mass * 9.81
    assert -obs["effort"][1] == pytest.approx(weight * arm, rel=0.25)
    assert (obs["effort"][7:] > 0.0).sum() >= 10  # flexing (closing) torques

    # The same actions (the same physics) where the goal is judged: the target held past
    # success_hold_s is not the goal, so no success.
    collection_env.reset(**GRASP_SCENE)
    collection_env.set_goal(other)
    for a in [*actions, actions[-1], actions[-1]]:
        _, _, terminated, truncated, info = collection_env.step(a)
        assert not terminated and not truncated and not info["is_success"]
    assert info["target_held_s"] >= HOLD


def test_lifting_and_holding_a_foreign_object_is_wrong_object(env):
    """The same shelf with the bottle as a distractor and the cube as the target (no blockers
    by the scene's truth): the expert, sent to the bottle, lifts and holds it as a success of
    the target would need, and the episode ends as wrong_object."""
    scene = sample_scene(GRASP_SCENE["seed"], "train", layer=1, cfg=CFG)
    bottle, cube, *rest = scene.objects
    swapped = dataclasses.replace(
        scene,
        target=cube.key,
        objects=(
            dataclasses.replace(cube, body="obj0"),
            dataclasses.replace(bottle, body="obj1"),
            *rest,
        ),
        blockers=(),
    )
    obs, info = env.reset(options={"scene": swapped})
    assert info["target"] == cube.name
    env.set_goal(bottle.name)
    _, (terminated, truncated, info, _) = _expert_run(env, obs)
    assert "wrong_object" in FAILURES
    assert terminated and not truncated and not info["is_success"]
    assert info["failure"] == "wrong_object" and info["wrong_object"] == bottle.name
    assert info["goal_held_s"] >= HOLD and info["steps"] < CFG.max_steps
    assert "goal_held" not in info["events"]  # a failure ends the step before the event


def _teleport_off_the_shelf(env, index: int) -> None:
    """Put object ``index`` in mid-air in front of the shelf, at rest: it falls to the floor."""
    d = env.data
    adr = object_qpos_address(env.model, env.world.object_bodies[index])
    d.qpos[adr : adr + 3] = (env.cfg.shelf_front_x - 0.3, 0.5, 1.2)
    d.qvel[:] = 0.0
    mujoco.mj_forward(env.model, d)


def test_a_blocker_lifted_and_held_is_a_removal(env, collection_env):
    obs, info = env.reset(seed=BLOCKED_SEED)
    scene = env.world.scene
    (body, relation, _), = scene.blockers  # fmt: skip
    index = env.object_index(body)
    name, target = scene.objects[index].name, info["target"]
    assert relation == "beside" and info["blockers_cleared"] == {name: False}

    # The sub-task's goal: held, an event only; still in the corridor, a few cm up.
    env.set_goal(body, terminate_on_success=False)
    actions, (terminated, truncated, info, _) = _expert_run(env, obs, until_goal_held=True)
    held_at = info["steps"]
    assert "goal_held" in info["events"] and info["goal"] == name
    assert not terminated and not truncated and info["failure"] is None
    assert not info["is_success"] and info["blockers_cleared"] == {name: False}

    # Collection's sub-task episodes: the same hold is that demo's success.
    obs, _ = collection_env.reset(seed=BLOCKED_SEED)
    collection_env.set_goal(body)
    for a in actions:
        obs, _, terminated, _, info = collection_env.step(a)
    assert terminated and info["is_success"] and info["steps"] == held_at

    # Without any set_goal (an agent that names nothing): the same actions lift and hold the
    # blocker, which is neither a failure nor the goal's event...
    env.reset(seed=BLOCKED_SEED)
    for a in actions:
        _, _, terminated, truncated, info = env.step(a)
        assert not terminated and not truncated and info["failure"] is None
        assert "goal_held" not in info["events"] and info["goal"] == target
    assert info["target_held_s"] == 0.0
    snap, hold = env.snapshot(), actions[-1]
    first = env.step(hold)[-1]
    env.restore(snap)
    again = env.step(hold)[-1]
    for key in ("target_lift", "target_held_s", "blockers_cleared", "failure"):
        assert first[key] == again[key]
    # ...and once taken off the shelf it is cleared, not knocked off.
    _teleport_off_the_shelf(env, index)
    for _ in range(10):
        _, _, terminated, _, info = env.step(hold)
        assert not terminated and info["failure"] is None
    assert info["blockers_cleared"] == {name: True}

    # A blocker never lifted that falls off the shelf is knocked off, as before.
    obs, _ = env.reset(seed=BLOCKED_SEED)
    _teleport_off_the_shelf(env, index)
    for _ in range(10):
        obs, _, terminated, _, info = env.step(obs["proprio"])
        if terminated:
            break
    assert terminated and info["failure"] == "knocked_off"
    assert info["blockers_cleared"] == {name: True}


@pytest.mark.parametrize("split", ["train", "unseen"])
def test_every_blocker_starts_in_the_targets_approach_region(split):
    """Scene truth agrees with the region: each blocker's drawn box overlaps it (300 scenes)."""
    n = 0
    for seed in range(300):
        scene = sample_scene(seed, split, cfg=CFG)
        lo, hi = approach_region(scene, shelf_layout(get_variant(scene.shelf_variant), 0.38))
        assert lo[0] == 0.38 and all(a < b for a, b in zip(lo, hi, strict=True))
        objects = {o.body: o for o in scene.objects}
        for body, _, _ in scene.blockers:
            o = objects[body]
            hx, hy = _half_footprint(get_object(o.key), o.yaw)
            half = np.array([hx, hy, o.extents[2] / 2])
            assert np.all(np.asarray(o.position) - half < hi), (seed, body)
            assert np.all(np.asarray(o.position) + half > lo), (seed, body)
            n += 1
    assert n > 150


def test_effort_is_the_servos_force_in_joint_order():
    cfg = SimConfig(image_size=16, render_depth=False, max_steps=20)
    eager, lazy = TieredShelfGraspEnv(cfg), TieredShelfGraspEnv(cfg, lazy_images=True)
    try:
        obs, _ = eager.reset(seed=1)
        lazy_obs, _ = lazy.reset(seed=1)
        assert obs["effort"].shape == (22,) and obs["effort"].dtype == np.float32
        assert eager.observation_space.contains(obs)
        np.testing.assert_array_equal(lazy_obs["effort"], obs["effort"])
        # A jump of the shoulder pitch (joint 2) and the index MCP: both servos work, the
        # shoulder's up to its torque limit; read back in proprio's (JOINTS) order.
        q = home_qpos().astype(np.float32)
        q[1] += 0.3
        q[10] += 0.5
        obs, *_ = eager.step(q)
        m, d, act = eager.model, eager.data, eager.world.robot.actuators
        np.testing.assert_array_equal(obs["effort"], d.actuator_force[act].astype(np.float32))
        assert abs(obs["effort"][1]) > 1.0 and abs(obs["effort"][10]) > 1e-3
        assert np.all(np.abs(obs["effort"]) <= m.actuator_forcerange[act, 1] + 1e-6)
        assert eager.observation_space.contains(obs)
        lazy_obs, *_ = lazy.step(q)
        np.testing.assert_array_equal(lazy_obs["effort"], obs["effort"])
    finally:
        eager.close()
        lazy.close()
