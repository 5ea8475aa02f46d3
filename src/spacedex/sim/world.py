"""Assemble one scene into a compiled MuJoCo model: floor, light, robot, shelf, objects, cameras."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from spacedex.sim import objects as objects_lib
from spacedex.sim.cameras import add_external_cameras, configure_fast_visuals
from spacedex.sim.config import HEAD_CAMERAS, SimConfig
from spacedex.sim.robot import ROBOT_BASE, ROBOT_CONTYPE, RobotIndex, add_robot
from spacedex.sim.scene import SceneSpec, build_scene
from spacedex.sim.shelf import DEPTH, ShelfLayout


@dataclasses.dataclass
class World:
    """A compiled scene and the indices the environment needs to read it."""

    model: mujoco.MjModel
    scene: SceneSpec
    shelf: ShelfLayout
    robot: RobotIndex
    object_bodies: tuple[str, ...]  # body name per object index (0 is the target)
    object_body_ids: np.ndarray
    object_qpos: np.ndarray  # (n_objects,) qpos address of each object's 7-D (pos, quat) block
    object_geoms: tuple[np.ndarray, ...]  # collision geom ids per object
    shelf_geoms: np.ndarray
    seg_lookup: dict[tuple[int, int], int]
    camera_positions: dict[str, tuple[float, float, float]]
    has_flex: bool


def build_world(scene: SceneSpec, cfg: SimConfig) -> World:
    spec = mujoco.MjSpec()
    spec.modelname = f"spacedex_{scene.shelf_variant}_{scene.seed}"
    spec.compiler.degree = False
    opt = spec.option
    opt.timestep = cfg.physics_dt
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    has_flex = scene.needs_discrete_integrator
    if has_flex:
        # Flex elasticity needs the discrete integrator, which rejects noslip; a high impratio
        # keeps grasped shells from creeping instead.
        opt.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
        opt.noslip_iterations = 0
        opt.impratio = cfg.flex_impratio
    else:
        opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{cfg.integrator.upper()}")
        opt.noslip_iterations = cfg.noslip_iterations
    spec.visual.global_.offwidth = max(640, cfg.image_size)
    spec.visual.global_.offheight = max(480, cfg.image_size)
    configure_fast_visuals(spec)

    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = (3.0, 3.0, 0.05)
    floor.rgba = (0.78, 0.78, 0.76, 1.0)
    light = spec.worldbody.add_light()
    light.name = "ceiling_light"
    light.pos = (0.3, 0.0, 2.6)
    light.dir = (0.0, 0.0, -1.0)
    light.castshadow = False
    light.diffuse = (0.55, 0.55, 0.55)

    add_robot(spec, cfg.robot_base, wrist_fovy=cfg.fovy_deg)
    shelf = build_scene(scene, spec, cfg)
    cams = add_external_cameras(spec, cfg.shelf_front_x, DEPTH, cfg.fovy_deg)
    model = spec.compile()

    bodies = tuple(o.body for o in scene.objects)
    body_ids = np.array([model.body(b).id for b in bodies], dtype=np.int64)
    object_geoms = tuple(
        np.flatnonzero(model.geom_bodyid == bid) for bid in body_ids
    )  # flex-only objects keep their rigid parts here; flex contacts are read separately
    seg_lookup: dict[tuple[int, int], int] = {}
    for index, body in enumerate(bodies):
        for key in objects_lib.object_segmentation_ids(model, body):
            seg_lookup[key] = index
    shelf_body = model.body("shelf").id
    robot = RobotIndex.from_model(model)
    assert np.all(model.geom_contype[robot.geoms] == ROBOT_CONTYPE)
    return World(
        model=model,
        scene=scene,
        shelf=shelf,
        robot=robot,
        object_bodies=bodies,
        object_body_ids=body_ids,
        object_qpos=np.array(
            [
                model.jnt_qposadr[model.body_jntadr[b]] if model.body_jntnum[b] else -1
                for b in body_ids
            ]
        ),
        object_geoms=object_geoms,
        shelf_geoms=np.flatnonzero(model.geom_bodyid == shelf_body),
        seg_lookup=seg_lookup,
        camera_positions={**cams, "wrist": (np.nan, np.nan, np.nan)},
        has_flex=has_flex,
    )


__all__ = ["HEAD_CAMERAS", "ROBOT_BASE", "World", "build_world"]
