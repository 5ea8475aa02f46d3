"""The robot model: joints in the documented order, limits, collision geometry, holding still."""

import mujoco
import numpy as np

from spacedex.sim.robot import (
    ARM_JOINTS,
    HAND_JOINTS,
    JOINTS,
    ROBOT_CONTYPE,
    RobotIndex,
    add_robot,
    home_qpos,
)


def _model():
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    add_robot(spec)
    return spec.compile()


def test_joint_and_actuator_layout():
    model = _model()
    assert len(ARM_JOINTS) == 7 and len(HAND_JOINTS) == 15 and len(JOINTS) == 22
    assert model.nu == 22
    assert [model.actuator(i).name for i in range(model.nu)] == list(JOINTS)
    for name in JOINTS:
        j = model.joint(name)
        assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_limited[j.id]
        lo, hi = model.jnt_range[j.id]
        assert lo < hi
    # Position actuators with force limits; ctrl range equals the joint range.
    robot = RobotIndex.from_model(model)
    for name, a in zip(JOINTS, robot.actuators, strict=True):
        np.testing.assert_allclose(
            model.actuator_ctrlrange[a], model.jnt_range[model.joint(name).id]
        )
        assert model.actuator_forcelimited[a] and model.actuator_forcerange[a, 1] > 0
        assert model.actuator_gainprm[a, 0] > 0 and model.actuator_biasprm[a, 1] < 0


def test_every_moving_link_has_collision_geometry():
    model = _model()
    robot = RobotIndex.from_model(model)
    for j in JOINTS:
        body = model.jnt_bodyid[model.joint(j).id]
        geoms = np.flatnonzero(model.geom_bodyid == body)
        assert any(
            model.geom_contype[g] == ROBOT_CONTYPE and model.geom_conaffinity[g] for g in geoms
        ), j
    assert robot.taxel_geoms.shape == (5, 4)


def test_arm_reach_is_rm75_class():
    model = _model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # zero pose: arm straight up
    shoulder = data.xpos[model.body("arm_link2").id]
    flange = data.xpos[model.body("hand").id]
    assert 0.58 <= np.linalg.norm(flange - shoulder) <= 0.66


def test_holds_home_pose_under_gravity():
    model = _model()
    data = mujoco.MjData(model)
    robot = RobotIndex.from_model(model)
    q = home_qpos()
    data.qpos[robot.qpos] = q
    data.ctrl[robot.actuators] = q
    mujoco.mj_step(model, data, nstep=500)
    assert np.abs(data.qpos[robot.qpos] - q).max() < 1e-3
    assert np.all(np.isfinite(data.qpos))


def test_thumb_opposes_the_fingers_in_front_of_the_palm():
    """The thumb stands out of the palm face and flexes towards the fingertips, so an object in
    front of the palm is clamped between the thumb and the curled fingers."""
    model = _model()
    data = mujoco.MjData(model)
    robot = RobotIndex.from_model(model)
    hand = model.body("hand").id

    def thumb_tip_in_hand(q):
        data.qpos[robot.qpos] = q
        mujoco.mj_forward(model, data)
        tip = data.site_xpos[robot.taxel_sites[0]].mean(axis=0)
        rot = data.xmat[hand].reshape(3, 3)
        return rot.T @ (tip - data.xpos[hand])

    open_q = home_qpos()
    flexed = open_q.copy()
    flexed[JOINTS.index("thumb_mcp")] = 1.0
    flexed[JOINTS.index("thumb_ip")] = 0.8
    a, b = thumb_tip_in_hand(open_q), thumb_tip_in_hand(flexed)
    assert a[0] > 0.06  # out in front of the palm face
    assert b[2] > a[2] + 0.015  # flexion moves the tip towards the fingertips
    index_tip = data.site_xpos[robot.taxel_sites[1]].mean(axis=0)
    assert index_tip[2] > 0  # sanity: fingers extend along +z of the hand
