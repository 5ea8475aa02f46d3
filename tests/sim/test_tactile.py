"""Fingertip taxels: a press on one finger lights that finger only, and the 60→5 reduction."""

import mujoco
import numpy as np
import pytest

from spacedex.sim.robot import FINGERS, JOINTS, RobotIndex, add_robot, home_qpos
from spacedex.sim.tactile import RAW_DIM, TactileSensor, reduce_tactile


def test_reduction_is_norm_then_mean():
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(7, RAW_DIM))
    expected = np.zeros((7, 5))
    for f in range(5):
        for k in range(4):
            start = (f * 4 + k) * 3
            expected[:, f] += np.linalg.norm(raw[:, start : start + 3], axis=1) / 4
    np.testing.assert_allclose(reduce_tactile(raw), expected, rtol=1e-12)


def test_reduction_rejects_wrong_width():
    with pytest.raises(ValueError, match="60"):
        reduce_tactile(np.zeros(59))


def _press_world(finger: str):
    """Robot with a fixed block placed just in front of ``finger``'s pad."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    add_robot(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    robot = RobotIndex.from_model(model)
    data.qpos[robot.qpos] = home_qpos()
    mujoco.mj_forward(model, data)
    f = FINGERS.index(finger)
    sites = robot.taxel_sites[f]
    centre = data.site_xpos[sites].mean(axis=0)
    normal = data.site_xmat[sites[0]].reshape(3, 3)[:, 0]
    block = spec.worldbody.add_body(name="block", pos=list(centre + normal * 0.018))
    block.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.012, 0.012, 0.012], rgba=[0.5, 0.5, 0.9, 1]
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[robot.qpos] = home_qpos()
    data.ctrl[robot.actuators] = home_qpos()
    return model, data, robot


@pytest.mark.parametrize("finger", ["index", "ring"])
def test_pressing_one_fingertip_lights_only_that_finger(finger):
    model, data, robot = _press_world(finger)
    sensor = TactileSensor(
        model, robot.taxel_geoms, robot.taxel_sites, resolution_n=0.00071, saturation_n=50.0
    )
    target = home_qpos()
    target[JOINTS.index(f"{finger}_mcp")] = 0.9  # curl the finger into the block
    data.ctrl[robot.actuators] = target
    mujoco.mj_step(model, data, nstep=400)
    reading = sensor.read(data)
    f = FINGERS.index(finger)
    per_finger = reading.raw.reshape(5, 4, 3)
    assert per_finger[f, :, 0].sum() > 0.05, "the pressed pad should read a normal force"
    others = [i for i in range(5) if i != f]
    assert np.all(per_finger[others] == 0)
    np.testing.assert_allclose(reading.reduced, reduce_tactile(reading.raw), rtol=1e-6)
    assert reading.reduced[f] > 0 and np.all(reading.reduced[others] == 0)
    # Quantised to the 0.71 mN resolution.
    steps = reading.raw.astype(np.float64) / 0.00071
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)
    # The normal force balances most of what the finger pushes with.
    assert per_finger[f, :, 0].sum() > np.abs(per_finger[f, :, 1:]).sum() * 0.5


def test_saturation_is_observable():
    model, data, robot = _press_world("index")
    sensor = TactileSensor(
        model, robot.taxel_geoms, robot.taxel_sites, resolution_n=0.00071, saturation_n=0.01
    )
    target = home_qpos()
    target[JOINTS.index("index_mcp")] = 0.9
    data.ctrl[robot.actuators] = target
    mujoco.mj_step(model, data, nstep=400)
    reading = sensor.read(data)
    assert reading.saturated.tolist() == [False, True, False, False, False]
    assert reading.raw.max() <= 0.01 + 1e-6
    assert reading.true_raw.max() > 0.01
