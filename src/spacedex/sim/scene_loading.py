"""Building an episode's world for ``TieredShelfGraspEnv``: :class:`SceneLoading` makes the
scene's MuJoCo model and data, puts the robot home and lets the objects settle, sets up the
tactile sensor and the lookups the judge reads (objects by geom and flex, robot and shelf
geoms, blockers, deformables, the approach region), and starts the episode's bookkeeping and
its instruction.
"""

from __future__ import annotations

import mujoco
import numpy as np

from spacedex.sim import objects as objects_lib
from spacedex.sim.obs_modes import MAX_OBJECTS
from spacedex.sim.robot import home_qpos
from spacedex.sim.scene import SceneSpec, approach_region
from spacedex.sim.tactile import TactileSensor
from spacedex.sim.world import World, build_world

_INSTRUCTIONS = (
    "grasp the {name}",
    "pick up the {name}",
    "get the {name} from the {layer} shelf",
    "take the {name} off the shelf",
)
_LAYER_WORDS = {1: "bottom", 2: "middle", 3: "top"}
_SETTLE_S = 0.3


class SceneLoading:
    """Scene loading of :class:`spacedex.sim.env.TieredShelfGraspEnv` (a mixin: ``_load`` is
    its construction's and each reset's; it starts the judge's bookkeeping too)."""

    def _load(self, scene: SceneSpec) -> None:
        self.world: World = build_world(scene, self.cfg)
        self.model = self.world.model
        self.data = mujoco.MjData(self.model)
        m, d, robot = self.model, self.data, self.world.robot
        q = home_qpos()
        d.qpos[robot.qpos] = q
        d.ctrl[robot.actuators] = q
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=round(_SETTLE_S / self.cfg.physics_dt))  # objects come to rest
        d.time = 0.0
        if self._camera_rig is not None and self._camera_rig.model is not m:
            self._close_rig()  # the next render opens one for this model (Sensing._rig)
        self.tactile = TactileSensor(
            m,
            robot.taxel_geoms,
            robot.taxel_sites,
            resolution_n=self.cfg.tactile_resolution_n,
            saturation_n=self.cfg.tactile_saturation_n,
            noise_n=self.cfg.tactile_noise_n,
        )
        self._sensor_rng = np.random.default_rng(scene.seed)
        n_obj = len(self.world.object_bodies)
        self._obj_of_geom = np.full(m.ngeom, -1, dtype=np.int64)
        self._obj_of_flex = np.full(max(m.nflex, 1), -1, dtype=np.int64)
        for (objtype, objid), index in self.world.seg_lookup.items():
            if objtype == mujoco.mjtObj.mjOBJ_GEOM:
                self._obj_of_geom[objid] = index
            elif objtype == mujoco.mjtObj.mjOBJ_FLEX:
                self._obj_of_flex[objid] = index
        self._is_robot = np.zeros(m.ngeom, dtype=bool)
        self._is_robot[robot.geoms] = True
        self._is_shelf = np.zeros(m.ngeom, dtype=bool)
        self._is_shelf[self.world.shelf_geoms] = True
        self._board_top = np.array(
            [self.world.shelf.layer(o.layer).board_top_z for o in scene.objects]
        )
        blockers = dict.fromkeys(self.object_index(b) for b, _, _ in scene.blockers)
        self._blockers = tuple(blockers)
        # Objects whose lift and hold is a failure: neither the target nor one of its blockers.
        self._foreign = np.ones(n_obj, dtype=bool)
        self._foreign[[0, *self._blockers]] = False
        # Deformables whose crushing ends the episode besides the goal: the target, its blockers.
        self._judged_deformables = tuple(
            i
            for i in (0, *self._blockers)
            if objects_lib.get_object(scene.objects[i].key).deformable
        )
        self._approach = tuple(np.asarray(v) for v in approach_region(scene, self.world.shelf))
        self._flex_verts: dict[int, tuple[int, int, float]] = {}
        for i, body in enumerate(self.world.object_bodies):
            f = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, f"{body}/flex")
            if f >= 0:
                adr, num = int(m.flex_vertadr[f]), int(m.flex_vertnum[f])
                self._flex_verts[i] = (adr, num, float(m.flex_radius[f]))
        self._goal = 0
        self._handled: set[int] = set()
        self._terminate_on_success = True
        self._start_goal()
        self._start_judging()
        self._steps = 0
        self.max_steps = self.cfg.max_steps + self.cfg.steps_per_blocker * len(scene.blockers)
        self._failure: str | None = None
        self._success = False
        self._visibility: dict[str, float] | None = None
        self._instruction = _INSTRUCTIONS[scene.seed % len(_INSTRUCTIONS)].format(
            name=scene.objects[0].name, layer=_LAYER_WORDS[scene.objects[0].layer]
        )
        assert n_obj <= MAX_OBJECTS
