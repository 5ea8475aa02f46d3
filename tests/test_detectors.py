"""The agent's own-sensing detectors: RemovalDetector on the robot's real kinematics,
EffortCollisionDetector on the real simulator (free motion stays quiet, a press on a board
fires), and the oracle kept under its name."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.detectors import (
    CollisionDetector,
    EffortCollisionDetector,
    OracleCollisionDetector,
    RemovalDetector,
)
from spacedex.expert.ik import ArmIK, ready_pose, solve_path
from spacedex.expert.side_grasp import SIDE_ROTATION
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv
from spacedex.sim.robot import N_ARM, home_qpos

TWO_TIPS = np.array([1.0, 0.8, 0.0, 0.0, 0.0])
ONE_TIP = np.array([1.0, 0.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def lift_path() -> tuple[list[np.ndarray], np.ndarray]:
    """Joints lifting the grasp site 6 cm straight up in 2 mm steps, and the site heights."""
    fk = ArmIK(None)
    start = np.array([0.42, -0.1, 0.62])
    q0 = ready_pose(fk, start, SIDE_ROTATION)
    pts = start + np.outer(np.linspace(0, 0.06, 31), [0, 0, 1])
    path, ok = solve_path(fk, q0, pts, SIDE_ROTATION)
    assert ok
    return path, fk.site_poses(np.array(path))[0][:, 2]


def _run(det: RemovalDetector, path, tactile, effort=None, hold_at_top: int = 0) -> list[bool]:
    qs = list(path) + [path[-1]] * hold_at_top
    tac = tactile if isinstance(tactile, list) else [tactile] * len(qs)
    return [det.update(t, q, effort) for t, q in zip(tac, qs, strict=True)]


def test_removal_fires_after_the_lift_is_held(lift_path):
    path, z = lift_path
    assert z[-1] - z[0] == pytest.approx(0.06, abs=2e-3)
    det = RemovalDetector(lift_m=0.04, hold_steps=5)
    fired = _run(det, path, TWO_TIPS, hold_at_top=10)
    first = fired.index(True)
    risen = int(np.argmax(z - z[0] >= 0.04))
    assert first == risen + 4  # 5 consecutive steps risen and held
    assert all(fired[first:])  # a level signal, like the simulator's held event
    assert det.rise == pytest.approx(0.06, abs=2e-3)


def test_removal_needs_the_rise_and_the_hold(lift_path):
    path, _ = lift_path
    still = [path[0]] * 40
    assert not any(_run(RemovalDetector(0.02, 3), still, TWO_TIPS))  # held, never lifted
    assert not any(_run(RemovalDetector(0.02, 3), path, np.zeros(5)))  # lifted, nothing held
    assert not any(_run(RemovalDetector(0.02, 3, min_fingers=2), path, ONE_TIP))
    assert any(_run(RemovalDetector(0.02, 3, min_fingers=1), path, ONE_TIP))


def test_a_lost_hold_starts_the_rise_over(lift_path):
    path, z = lift_path
    # The hold lets go halfway: the rise is measured again from where it re-forms.
    tac = [TWO_TIPS if t != 15 else np.zeros(5) for t in range(len(path))]
    det = RemovalDetector(lift_m=0.04, hold_steps=1)
    assert not any(_run(det, path, tac))
    assert det.start_z == pytest.approx(z[16])
    tolerant = RemovalDetector(lift_m=0.04, hold_steps=1, gap_steps=1)  # a one-step flicker
    assert any(_run(tolerant, path, tac))


def test_a_squeezing_hand_counts_as_a_hold_only_with_efforts(lift_path):
    path, _ = lift_path
    grip = np.zeros(22)
    grip[N_ARM:] = 0.3  # 4.5 N·m over the hand's joints: closed on something
    det = RemovalDetector(0.03, 3, grip_effort_nm=2.0)
    assert any(_run(det, path, np.zeros(5), grip))
    assert not any(_run(RemovalDetector(0.03, 3, grip_effort_nm=2.0), path, np.zeros(5)))
    assert not any(_run(RemovalDetector(0.03, 3, grip_effort_nm=2.0), path, np.zeros(5),
                        np.zeros(22)))  # fmt: skip


def test_removal_settings_are_checked():
    with pytest.raises(ValueError, match="lift_m"):
        RemovalDetector(lift_m=0.0)
    with pytest.raises(ValueError, match="hold_steps"):
        RemovalDetector(hold_steps=0)


def test_the_oracle_detector_keeps_its_behaviour_and_old_name():
    assert CollisionDetector is OracleCollisionDetector
    d = OracleCollisionDetector(force_n=10.0, persist_steps=4)
    assert not d.update(3.0, ("shelf_contact",))
    assert d.update(12.0, ("shelf_contact",))
    assert [d.update(1.0) for _ in range(4)] == [False, False, False, True]


# -- the effort detector on the simulator --------------------------------------------------------


@pytest.fixture(scope="module")
def env():
    e = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False), lazy_images=True)
    yield e
    e.close()


def _clear(env, seed: int) -> None:
    env.reset(seed=seed, options={"split": "train", "shelf_variant": "oak_plain"})
    u = env.unwrapped
    names = list(u.world.object_bodies)
    for k, name in enumerate(names[1:], start=1):
        u.put_aside(name, (-0.45, -0.9 + 0.12 * k, 0.1))
    u.set_goal(names[1])
    u.put_aside(names[0], (-0.45, 0.9, 0.1))


def _drive(env, det: EffortCollisionDetector, commands) -> tuple[list[bool], list[float]]:
    fired, force = [], []
    u = env.unwrapped
    for a in commands:
        obs, _, term, trunc, info = env.step(np.asarray(a, np.float32))
        effort = (
            obs["effort"] if "effort" in obs else u.data.actuator_force[u.world.robot.actuators]
        )
        fired.append(det.update(effort, a, obs["proprio"], obs["qvel"], obs["tactile"]))
        force.append(info["shelf_contact_force"])
        if term or trunc:
            break
    return fired, force


def _approach(board_top: float, y: float = -0.15):
    """Home, a ready pose in front of layer 2, and in over its board at 1 cm per step."""
    fk = ArmIK(None)
    start, inside = np.array([0.28, y, board_top + 0.07]), np.array([0.5, y, board_top + 0.07])
    q0 = ready_pose(fk, start, SIDE_ROTATION)
    blend = [(1 - w) * home_qpos() + w * q0 for w in 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, 31))]
    path, _ = solve_path(fk, q0, np.linspace(start, inside, 23)[1:], SIDE_ROTATION)
    return fk, blend + path + [path[-1]] * 5


def test_free_motion_does_not_fire_and_a_press_on_a_board_does(env):
    _clear(env, 0)
    top = env.unwrapped.world.shelf.layer(2).board_top_z
    fk, free = _approach(top)
    det = EffortCollisionDetector(threshold=10.0, persist_steps=1)
    fired, force = _drive(env, det, free)
    assert max(force) == 0.0 and not any(fired)  # the glide out of home and the entry
    # Down onto the board at 2 mm per step (the fingertips hang 4.6 cm below the site).
    site = fk.site_poses(np.asarray(free[-1]))[0]
    pts = site + np.outer(np.linspace(0, 0.08, 41)[1:], [0, 0, -1])
    press, _ = solve_path(fk, free[-1], pts, SIDE_ROTATION)
    fired, force = _drive(env, det, press)
    force = np.array(force)
    first_hard = int(np.argmax(force > 10.0))
    assert force.max() > 10.0 and not any(fired[: max(first_hard - 1, 0)])
    assert any(fired[first_hard : first_hard + 2])  # within a step of the truth
    assert det.trigger()["force_n"] >= 10.0


def test_the_first_update_after_reset_only_stores_the_state(env):
    _clear(env, 0)
    det = EffortCollisionDetector(threshold=1.0)
    obs = env.unwrapped.observe()
    # A stale state would predict nonsense; without one nothing is predicted at all.
    assert not det.update(np.full(22, 50.0), home_qpos(), obs["proprio"], obs["qvel"])
    assert det.force == 0.0
    with pytest.raises(ValueError, match="threshold"):
        EffortCollisionDetector(threshold=0.0)
