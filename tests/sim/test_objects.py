"""Object registry invariants and real MuJoCo behaviour: resting, rolling, squeezing."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from spacedex.errors import InputError
from spacedex.sim import objects as objects_mod
from spacedex.sim.config import CATEGORIES, SimConfig
from spacedex.sim.objects import (
    REGISTRY,
    add_object,
    deformation,
    get_object,
    object_needs_discrete_integrator,
    object_qpos_address,
    object_segmentation_ids,
    objects_for,
)
from spacedex.sim.shelf import SHELF_VARIANTS, add_shelf

DT = 0.002


def _spec(discrete: bool) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.option.timestep = DT
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    if discrete:  # flex elasticity needs it; noslip is then rejected, impratio replaces it
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
        spec.option.impratio = SimConfig().flex_impratio
    else:
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.noslip_iterations = SimConfig().noslip_iterations
    return spec


def _step(model: mujoco.MjModel, data: mujoco.MjData, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        mujoco.mj_step(model, data)


# -- registry ---------------------------------------------------------------------------------


def test_counts_and_categories() -> None:
    train, unseen = objects_for("train"), objects_for("unseen")
    assert len(train) >= 50 and len(unseen) >= 30
    for cat in CATEGORIES:
        assert objects_for("train", cat) and objects_for("unseen", cat)
    assert {o.kind for o in REGISTRY} == set(objects_mod.KINDS)


def test_keys_and_names_unique_and_splits_disjoint() -> None:
    assert len({o.key for o in REGISTRY}) == len(REGISTRY)
    assert len({o.name for o in REGISTRY}) == len(REGISTRY)
    train, unseen = objects_for("train"), objects_for("unseen")
    assert not {o.key for o in train} & {o.key for o in unseen}
    assert not {o.name for o in train} & {o.name for o in unseen}
    assert not {(o.shape, o.colour) for o in train} & {(o.shape, o.colour) for o in unseen}
    # Some unseen objects have shapes never seen in training.
    assert {o.shape for o in unseen} - {o.shape for o in train}


def test_registry_is_deterministic() -> None:
    assert objects_mod._build_registry() == REGISTRY


def test_sizes_masses_and_frictions_are_realistic() -> None:
    mass_range = {"can": (0.2, 0.4), "fruit": (0.1, 0.25), "box": (0.05, 0.5), "cube": (0.05, 0.5)}
    for o in REGISTRY:
        assert o.extents[2] <= 0.16, o.key  # fits under every ceiling with room for a hand
        assert 0.035 <= min(o.extents[:2]) <= 0.095, o.key  # graspable by a human-sized hand
        lo, hi = mass_range.get(o.kind, (0.02, 0.5))
        assert lo <= o.mass <= hi, o.key
        assert o.condim in (4, 6)
        if o.category == "cylinder":
            assert o.condim == 6 and 1e-4 <= o.friction[2] <= 5e-4
        if o.category == "spherical":
            assert o.friction[0] <= 0.45
        if o.kind == "bag":
            assert o.mass <= 0.15
        assert object_needs_discrete_integrator(o) == (o.category == "deformable")


def test_bad_keys_split_and_category_are_named() -> None:
    with pytest.raises(InputError, match="soda_can"):
        get_object("unicorn")
    with pytest.raises(InputError, match="unseen"):
        objects_for("test")
    with pytest.raises(InputError, match="cylinder"):
        objects_for("train", "liquid")


# -- physics ----------------------------------------------------------------------------------


def _rest_height(model: mujoco.MjModel, data: mujoco.MjData, obj, body: str) -> float:
    """Lowest point of the object above the world floor."""
    if obj.deformable:
        flex = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, f"{body}/flex")
        adr, n = model.flex_vertadr[flex], model.flex_vertnum[flex]
        return float(data.flexvert_xpos[adr : adr + n, 2].min() - model.flex_radius[flex])
    return float(data.body(body).xpos[2] - obj.extents[2] / 2)


@pytest.mark.parametrize("layer", [1, 2, 3])
@pytest.mark.parametrize("category", CATEGORIES)
def test_dropped_object_comes_to_rest_on_the_board(layer: int, category: str) -> None:
    obj = objects_for("train", category)[layer]
    spec = _spec(obj.deformable)
    layout = add_shelf(spec, SHELF_VARIANTS["oak_plain"], 0.42)
    top = layout.layer(layer).board_top_z
    add_object(spec, obj, "obj0", [0.62, 0.05, top + obj.extents[2] / 2 + 0.01], yaw=0.4)
    model = spec.compile()
    data = mujoco.MjData(model)
    _step(model, data, 1.5)
    assert _rest_height(model, data, obj, "obj0") == pytest.approx(top, abs=2e-3)
    assert np.abs(data.qvel).max() < 0.02
    assert deformation(model, data, "obj0") < 0.05


def test_laid_down_cylinder_rolls_then_slows() -> None:
    obj = next(o for o in objects_for("train", "cylinder") if o.kind == "can")
    spec = _spec(False)
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1], friction=[0.5, 0.005, 1e-4]
    )
    r = obj.extents[0] / 2
    add_object(spec, obj, "can", [0.0, 0.0, r + 0.001])
    model = spec.compile()
    data = mujoco.MjData(model)
    # Lay it down with its axis along y and push it along x.
    data.qpos[3:7] = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
    data.qvel[0] = 0.5
    data.qvel[3:6] = [0.0, 0.0, -0.5 / r]  # rolling without slip (body frame: axis is local z)
    _step(model, data, 0.5)
    v_early = np.linalg.norm(data.qvel[:2])
    x_early = data.qpos[0]
    _step(model, data, 2.5)
    v_late = np.linalg.norm(data.qvel[:2])
    assert x_early > 0.15  # it rolled
    assert data.qpos[2] == pytest.approx(r, abs=2e-3)  # still lying, on its side
    assert v_late < v_early - 0.03  # rolling friction slows it down
    assert data.qpos[0] > x_early + 0.3  # but it keeps rolling for a while


def _squeeze(obj, forces: list[float], hold: float = 0.5, release: float = 0.5):
    """Two plates on slide joints press the object's sides with a constant force each."""
    spec = _spec(True)
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    add_object(spec, obj, "obj0", [0.0, 0.0, obj.extents[2] / 2 + 1e-3])
    for side in (-1, 1):
        plate = spec.worldbody.add_body(
            name=f"plate{side}",
            pos=[0, side * (obj.extents[1] / 2 + 0.012), obj.extents[2] / 2],
            gravcomp=1,
        )
        plate.add_joint(
            name=f"plate{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0], damping=5.0
        )
        plate.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.01, 0.04], mass=0.2)
    model = spec.compile()
    data = mujoco.MjData(model)
    dofs = [model.jnt_dofadr[model.joint(f"plate{s}").id] for s in (-1, 1)]
    flex = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "obj0/flex")
    _step(model, data, 0.3)
    rest = data.flexvert_xpos.copy()
    under = []
    for force in forces:
        data.qfrc_applied[dofs] = [force, -force]
        _step(model, data, hold)
        under.append(deformation(model, data, "obj0"))
    # How much narrower the shell got where the plates press (their 8 cm high band).
    band = np.abs(rest[:, 2] - obj.extents[2] / 2) < 0.04
    shape_change = float(np.ptp(rest[band, 1]) - np.ptp(data.flexvert_xpos[band, 1]))
    data.qfrc_applied[dofs] = [-3.0, 3.0]  # pull the plates away
    _step(model, data, release)
    assert model.flex_vertnum[flex] >= 30
    return under, shape_change, deformation(model, data, "obj0")


def test_deformable_dents_under_a_grip_and_recovers() -> None:
    obj = next(o for o in objects_for("train", "deformable") if o.kind == "carton")
    under, change, after = _squeeze(obj, [3.0, 8.0, 14.0])
    assert under[0] < under[1] < under[2]  # the measure grows with force
    assert under[2] > 0.03 and change > 1.5e-3  # dented by millimetres
    assert under[2] < SimConfig().crush_threshold  # a normal grip does not crush it
    assert after < 0.5 * under[2]  # and it springs back


def test_overs_squeezed_bag_stays_crushed() -> None:
    obj = next(o for o in objects_for("train", "deformable") if o.kind == "bag")
    under, _change, after = _squeeze(obj, [5.0, 20.0, 45.0])
    assert under[0] < under[1] < under[2]
    assert under[2] > SimConfig().crush_threshold
    assert after > 0.1  # plastic: it does not spring back


def test_segmentation_ids_match_rendered_pixels() -> None:
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    carton = next(o for o in objects_for("train", "deformable") if o.kind == "carton")
    cube = objects_for("train", "cuboid")[0]
    add_object(spec, carton, "obj0", [0.0, 0.0, carton.extents[2] / 2])
    add_object(spec, cube, "obj1", [0.0, 0.11, cube.extents[2] / 2])
    spec.worldbody.add_camera(name="cam", pos=[0.4, 0.05, 0.2], xyaxes=[0, 1, 0, -0.4, 0, 1])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    try:
        renderer = mujoco.Renderer(model, 64, 64)
    except Exception as e:  # no GL context on this machine
        pytest.skip(f"rendering unavailable: {e}")
    renderer.enable_segmentation_rendering()
    renderer.update_scene(data, camera="cam")
    seg = renderer.render()  # (H, W, 2): objid, objtype
    seen = {(int(t), int(i)) for i, t in seg.reshape(-1, 2) if i >= 0}
    renderer.close()
    carton_ids, cube_ids = (
        object_segmentation_ids(model, "obj0"),
        object_segmentation_ids(model, "obj1"),
    )
    assert carton_ids == {(int(mujoco.mjtObj.mjOBJ_FLEX), 0)}  # flex pixels report the flex
    assert carton_ids <= seen and cube_ids & seen
    assert not carton_ids & cube_ids


def test_pose_address_is_free_joint_layout_for_every_kind() -> None:
    spec = mujoco.MjSpec()
    carton = next(o for o in objects_for("train", "deformable") if o.kind == "carton")
    cube = objects_for("train", "cuboid")[0]
    add_object(spec, carton, "obj0", [0.6, -0.2, 0.4], yaw=0.3)
    add_object(spec, cube, "obj1", [0.5, 0.1, 0.4], yaw=0.3)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for body, pos in (("obj0", [0.6, -0.2, 0.4]), ("obj1", [0.5, 0.1, 0.4])):
        adr = object_qpos_address(model, body)
        np.testing.assert_allclose(data.qpos[adr : adr + 3], pos, atol=1e-9)
        yaw_quat = [math.cos(0.15), 0, 0, math.sin(0.15)]
        # A deformable's quaternion is relative to its placement yaw; xquat is world orientation.
        expected = [1, 0, 0, 0] if body == "obj0" else yaw_quat
        np.testing.assert_allclose(data.qpos[adr + 3 : adr + 7], expected, atol=1e-9)
        np.testing.assert_allclose(data.body(body).xquat, yaw_quat, atol=1e-9)
        data.qpos[adr : adr + 3] += [0.0, 0.0, 0.1]
    mujoco.mj_forward(model, data)
    assert data.body("obj0").xpos[2] == pytest.approx(0.5) and data.body("obj1").xpos[
        2
    ] == pytest.approx(0.5)
