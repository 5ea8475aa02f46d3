"""The Gymnasium environment ``SpaceDex/TieredShelfGrasp-v0``.

One episode is one scene: a shelf variant, a goal object on one of three layers and distractors,
some blocking it. The action is 22 joint-position targets (7 arm + 15 hand) held for one control
period (``SimConfig.control_hz``, 20 Hz by default, 25 physics steps of 2 ms). Outcomes are
documented in ``docs/world.md``; in short:

* success: the scene's target (``SceneSpec.objects[0]``, the one the instruction names) is raised
  ``success_lift_m`` above where it rested, touched by the hand and clear of every board, for
  ``success_hold_s`` without a break. The environment judges it on the target whatever
  ``set_goal`` says: ``set_goal`` only steers the current sub-task's diagnostics (``goal_*`` in
  ``info``, the ``goal_held`` and ``slip_or_drop`` events, ``head_mask``). Only an env made with
  ``subtask_success=True`` (the privileged expert's data collection, ``spacedex.expert.collect``)
  ends an episode as a success when the goal given to ``set_goal(..., terminate_on_success=True)``
  is held, as one-grasp demos of a blocker need; evaluation never does;
* terminal failures: ``shelf_collision`` (robot–shelf contact force above ``collision_force_n``),
  ``deformable_crushed`` (the target's, a blocker's or the goal's deformation above
  ``crush_threshold``), ``knocked_off`` (another object fell off its board), ``wrong_object``
  (an object that is neither the target nor one of its blockers, ``SceneSpec.blockers``, was
  lifted and held as success would require), ``instability`` (NaN or a MuJoCo warning; the state
  is rolled back);
* at the step limit the episode is truncated as ``slip_or_drop`` if the target (with
  ``subtask_success``: the goal) was lifted and then lost, otherwise ``timeout``.

Lighter shelf contacts and drops are reported in ``info`` without ending the episode, so an agent
can recover locally. ``info["blockers_cleared"]`` says, for each of the scene's blockers, whether
it is out of the target's approach region (``spacedex.sim.scene.approach_region``); like the
other scene truth in ``info`` it is for the evaluator's records, not for control.

What the observation holds is set by ``obs_mode`` (``spacedex.sim.obs_modes``): made directly,
the env is the evaluator's simulator and defaults to ``privileged``; ``gym.make`` (registered in
``spacedex.sim.registration``) defaults to ``rgb``, which holds nothing a real robot lacks. The
episode judge is ``spacedex.sim.judge``, the sensors and renderer ``spacedex.sim.sensing``.
User reference: ``docs/environment.md``.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from spacedex.errors import InputError
from spacedex.sim.config import HEAD_CAMERAS, SPLITS, SimConfig
from spacedex.sim.env_inputs import (
    RESET_OPTIONS,
    check_action,
    check_options,
    check_seed,
    reset_scene,
)
from spacedex.sim.judge import FAILURES, EpisodeJudge
from spacedex.sim.obs_modes import (
    INSTRUCTION_CHARSET,
    MAX_OBJECTS,
    OBS_MODES,
    check_obs_mode,
    observation_space,
)
from spacedex.sim.registration import ENV_ID, episode_step_limit
from spacedex.sim.robot import home_qpos
from spacedex.sim.scene import SceneSpec, sample_scene
from spacedex.sim.scene_loading import _SETTLE_S, SceneLoading
from spacedex.sim.sensing import Sensing

# Re-exported: these names were defined here before the env was split into modules.
__all__ = [
    "ENV_ID", "FAILURES", "INSTRUCTION_CHARSET", "MAX_OBJECTS", "OBS_MODES", "RESET_OPTIONS",
    "EnvSnapshot", "TieredShelfGraspEnv", "episode_step_limit",
]  # fmt: skip

_CHECKS_PER_CONTROL_STEP = 5  # contact checks per control period (every 10 ms at 20 Hz)
_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)
# Everything mj_step reads or integrates (qpos, qvel, act, ctrl, warm start, mocap, time, ...).
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# Python-side episode state that decides outcomes: a snapshot carries it with the physics.
_BOOKKEEPING = (
    "_goal", "_goal_rest_z", "_handled", "_terminate_on_success", "_held_for", "_lifted",
    "_dropped", "_touched", "_steps", "_failure", "_success",
    "_rest_z", "_obj_held_s", "_target_lifted", "_target_dropped", "_wrong",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class EnvSnapshot:
    """What ``TieredShelfGraspEnv.snapshot`` returns; opaque to callers."""

    scene: SceneSpec
    state: np.ndarray
    bookkeeping: dict[str, Any]
    rng_state: dict[str, Any]


class TieredShelfGraspEnv(SceneLoading, EpisodeJudge, Sensing, gym.Env):
    """The tiered-shelf grasping task (see the module docstring; ``docs/environment.md``).

    ``obs_mode`` picks the observation's keys (``spacedex.sim.obs_modes``): ``rgb``, ``rgbd``
    or ``privileged`` (the default here, for the evaluator's and collector's own use; ``gym.make``
    defaults to ``rgb``). ``task_description`` (and ``task``) is the episode's instruction.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        cfg: SimConfig | None = None,
        *,
        split: str = "train",
        render_mode: str | None = None,
        lazy_images: bool = False,
        subtask_success: bool = False,
        obs_mode: str = "privileged",
    ) -> None:
        self.cfg = cfg if cfg is not None else SimConfig()
        if not isinstance(self.cfg, SimConfig):
            raise InputError(f"cfg has type {type(self.cfg).__name__}; expected a SimConfig")
        check_obs_mode(obs_mode, self.cfg)
        self.obs_mode = obs_mode
        # Privileged data collection only: holding a set_goal goal (a blocker) is the episode's
        # success. Off, success is always the scene target's (evaluation judges the instruction).
        self.subtask_success = bool(subtask_success)
        # Observations render their images on first read (spacedex.sim.observation): for
        # agents that read them every few steps. Off, every observation is a plain dict.
        self.lazy_images = bool(lazy_images)
        if split not in SPLITS:
            raise InputError(f"split={split!r} is not valid; expected one of {list(SPLITS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InputError(
                f"render_mode={render_mode!r}; expected None or one of {self.metadata['render_modes']}"
            )
        self.split = split
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.cfg.control_hz}
        self._load(sample_scene(0, split, cfg=self.cfg))
        lo, hi = self.world.robot.ctrl_low, self.world.robot.ctrl_high
        self.action_space = spaces.Box(
            lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32
        )
        self.observation_space = observation_space(obs_mode, self.cfg, self._effort_bounds())

    # -- Gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        check_seed(seed)
        options = check_options(options)
        super().reset(seed=seed)
        scene = reset_scene(options, seed, self.split, self.np_random, self.cfg)
        self._load(scene)
        obs = self._observe()
        info = self._info(events=[])
        info["target_visibility"] = self.target_visibility()
        info["blockers"] = [list(b) for b in scene.blockers]
        return obs, info

    def step(self, action):
        a = check_action(action)
        m, d, robot = self.model, self.data, self.world.robot
        d.ctrl[robot.actuators] = np.clip(a, robot.ctrl_low, robot.ctrl_high)
        events: list[str] = []
        failure: str | None = None
        shelf_force, strongest = 0.0, None  # strongest: (robot geom, shelf geom) ids
        saved = (d.time, d.qpos.copy(), d.qvel.copy(), d.act.copy())
        warn0 = sum(d.warning[w].number for w in _WARNINGS)
        per_check = self.cfg.n_substeps // _CHECKS_PER_CONTROL_STEP
        for k in range(_CHECKS_PER_CONTROL_STEP):
            n = (
                per_check
                if k < _CHECKS_PER_CONTROL_STEP - 1
                else self.cfg.n_substeps - per_check * k
            )
            mujoco.mj_step(m, d, nstep=n)
            unstable = sum(d.warning[w].number for w in _WARNINGS) > warn0
            if unstable or not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
                d.time, d.qpos[:], d.qvel[:], d.act[:] = saved
                mujoco.mj_forward(m, d)
                failure = "instability"
                break
            force, pair = self._robot_shelf_contact()
            if force > shelf_force:
                shelf_force, strongest = force, pair
        shelf_contact = self._contact_names(strongest) if strongest is not None else None
        self._steps += 1
        if failure is None:
            failure = self._update_outcome(shelf_force, events)
        hold = self.cfg.success_hold_s - 1e-9
        if self.subtask_success:
            # Collection: holding a sub-task's goal (a blocker demo) ends its episode, unless
            # set_goal said it is an intermediate one.
            success = failure is None and self._held_for >= hold and self._terminate_on_success
        else:  # the evaluator's criterion: the instruction's target, whatever the goal is
            success = failure is None and bool(self._obj_held_s[0] >= hold)
        terminated = success or failure is not None
        truncated = not terminated and self._steps >= self.max_steps
        if truncated:
            dropped = self._dropped if self.subtask_success else self._target_dropped
            failure = "slip_or_drop" if dropped else "timeout"
        self._failure = failure
        self._success = success
        reward = 1.0 if success else 0.0
        info = self._info(events, shelf_force, shelf_contact)
        return self._observe(), reward, terminated, truncated, info

    def render(self):
        """2×2 tile of the left, front, right and wrist views (rgb_array)."""
        if self.render_mode != "rgb_array":
            return None
        views = [self._rig.rgb(self.data, c) for c in (*HEAD_CAMERAS, "wrist")]
        top = np.concatenate(views[:2], axis=1)
        bottom = np.concatenate(views[2:], axis=1)
        return np.concatenate([top, bottom], axis=0)

    def close(self) -> None:
        self._close_rig()

    @property
    def task_description(self) -> str:
        """The episode's instruction (LeRobot reads it by this name through ``env.call``)."""
        return self._instruction

    @property
    def task(self) -> str:
        """The episode's instruction, by the other name LeRobot's rollouts try."""
        return self._instruction

    # -- task control for agents -----------------------------------------------------------

    def set_goal(self, body_or_name: str, *, terminate_on_success: bool = True) -> None:
        """Make another scene object the goal (e.g. a blocker to remove) without a reset.

        The goal steers the sub-task's diagnostics (``info["goal"]``, ``goal_lift``,
        ``goal_held_s``, ``goal_touched``, the ``goal_held`` and ``slip_or_drop`` events, the
        observation's ``head_mask``) and exempts the objects that were goals from
        ``knocked_off``. Success and termination stay the scene target's; only an env made with
        ``subtask_success=True`` ends the episode as a success when this goal is held and
        ``terminate_on_success`` is set (the privileged expert's one-grasp demos)."""
        index = self.object_index(body_or_name)
        self._handled.add(self._goal)
        self._goal = index
        self._terminate_on_success = terminate_on_success
        self._start_goal()

    def put_aside(self, body_or_name: str, point: Sequence[float]) -> None:
        """Take an object off the shelf as if a robot had carried it away: its body is moved
        to ``point`` (orientation kept, at rest), dropped there with the robot holding still
        for the reset's settling time, and no longer counted as knocked off. For demos that
        start where a removal left the scene (``spacedex collect --cleared-fraction``)."""
        index = self.object_index(body_or_name)
        if index == self._goal:
            raise InputError(f"{body_or_name!r} is the current goal; set another goal first")
        m, d = self.model, self.data
        name = self.world.object_bodies[index]
        point = np.asarray(point, np.float64)
        joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/joint")
        if m.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE:
            d.qpos[m.jnt_qposadr[joint] : m.jnt_qposadr[joint] + 3] = point
        else:  # a deformable's holder slides along x, y, z in world coordinates (objects.py)
            for axis, value in zip("xyz", point, strict=True):
                j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/{axis}")
                d.qpos[m.jnt_qposadr[j]] = value
        root = m.body_rootid[self.world.object_body_ids[index]]
        d.qvel[m.body_rootid[m.dof_bodyid] == root] = 0.0  # the whole object at rest
        self._handled.add(index)
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=round(_SETTLE_S / self.cfg.physics_dt))

    def put_robot_home(self) -> None:
        """Put the robot at home, at rest and commanded there, as the agent's place-aside
        leaves it, and let the scene settle for the reset's settling time. The episode's step
        count starts again: what follows is a new demonstration (``spacedex collect
        --removed-fraction``, after a real removal), so the goal's lift is counted from where it
        has settled: a target that toppled as the hand left counted from its upright height."""
        m, d, robot = self.model, self.data, self.world.robot
        q = home_qpos()
        d.qpos[robot.qpos] = q
        d.qvel[robot.qvel] = 0.0
        d.ctrl[robot.actuators] = q
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=round(_SETTLE_S / self.cfg.physics_dt))
        self._steps = 0
        self._start_goal()
        self._start_judging()

    def observe(self) -> dict[str, Any]:
        """The observation now, without stepping (after ``set_goal`` its mask is the new goal's)."""
        return self._observe()

    @property
    def goal(self) -> str:
        return self.world.scene.objects[self._goal].name

    @property
    def goal_index(self) -> int:
        """Index of the current goal in ``world.scene.objects`` (0, the target, after reset)."""
        return self._goal

    def snapshot(self) -> EnvSnapshot:
        """The episode's state now: physics (``mjSTATE_INTEGRATION``) and the outcome bookkeeping.

        ``restore`` returns to it within the same scene, e.g. to hand a policy's state to the
        expert (``spacedex.expert.dagger``); stepping on from a restored snapshot with the same
        actions gives the same trajectory.
        """
        m, d = self.model, self.data
        state = np.empty(mujoco.mj_stateSize(m, _STATE_SPEC))
        mujoco.mj_getState(m, d, state, _STATE_SPEC)
        book = {k: copy.copy(getattr(self, k)) for k in _BOOKKEEPING}  # sets and arrays too
        rng = self._sensor_rng.bit_generator.state
        return EnvSnapshot(self.world.scene, state, book, rng)

    def restore(self, snap: EnvSnapshot) -> dict[str, Any]:
        """Return to ``snap`` (taken in this scene, since the last reset); the observation there."""
        if snap.scene is not self.world.scene:
            raise InputError("this snapshot was taken in another scene; reset to that scene first")
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, snap.state, _STATE_SPEC)
        mujoco.mj_forward(m, d)
        for k, v in snap.bookkeeping.items():
            setattr(self, k, copy.copy(v))  # the snapshot stays restorable again
        obs = self._observe()
        # After the observation's noise draw: the steps that follow draw what they drew before.
        self._sensor_rng.bit_generator.state = snap.rng_state
        return obs

    # The two hand-outs of perception's types (tests/test_layers.py KNOWN names this module).

    def head_camera(self, view: str):
        """The calibration of head camera ``view`` now (``perception.goal.HeadCamera``)."""
        from spacedex.perception.goal import HeadCamera

        if view not in HEAD_CAMERAS:
            raise InputError(f"unknown head view {view!r}; expected one of {list(HEAD_CAMERAS)}")
        cam = self.data.cam(view)
        return HeadCamera(
            float(self.model.camera(view).fovy[0]), cam.xpos.copy(), cam.xmat.reshape(3, 3).copy()
        )

    def scene_truth(self):
        """Ground truth for the planner's ``sim`` back-ends: objects, per-view renders, blockers."""
        from spacedex.perception.scene_truth import (
            BlockRelation,
            ObjectTruth,
            SceneTruth,
            ViewTruth,
        )

        d, rig, scene = self.data, self._rig, self.world.scene
        objects = tuple(
            ObjectTruth(o.name, o.category, o.layer, tuple(d.xipos[b]), o.extents)
            for o, b in zip(scene.objects, self.world.object_body_ids, strict=True)
        )
        views = {}
        for view in HEAD_CAMERAS:
            unoccluded = {o.name: rig.count_alone(d, view, i) for i, o in enumerate(scene.objects)}
            views[view] = ViewTruth(view, rig.rgb(d, view), rig.segmentation(d, view), unoccluded)
        name_of = {o.body: o.name for o in scene.objects}
        relations = tuple(
            BlockRelation(name_of[blocker], scene.objects[0].name, relation)
            for blocker, relation, _ in scene.blockers
        )
        return SceneTruth(objects, views, relations)

    def object_index(self, body_or_name: str) -> int:
        """Index of a scene object (0 is the target) by its body or its name."""
        for i, o in enumerate(self.world.scene.objects):
            if body_or_name in (o.body, o.name):
                return i
        names = [o.name for o in self.world.scene.objects]
        raise InputError(f"no object {body_or_name!r} in this scene; objects: {names}")
