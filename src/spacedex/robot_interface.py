"""The agent's boundary to a robot: ``RobotInterface`` (what any robot, simulated or real, must
offer), ``StepFeedback`` (what it reports after each action) and ``SimRobot``, the adapter over
the simulator. A real-robot adapter implements the same two methods and whichever optional
capabilities it can sense."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from spacedex.data.schema import HEAD_VIEWS
from spacedex.errors import InputError


@dataclasses.dataclass
class StepFeedback:
    """What the robot reports after one action. Real adapters fill what they can sense."""

    events: tuple[str, ...] = ()  # e.g. "shelf_contact", "goal_held"
    shelf_contact_force: float = 0.0  # N; 0 where the robot cannot sense it
    terminated: bool = False  # the episode is over (success or a terminal failure)
    truncated: bool = False  # the step budget ran out
    success: bool = False
    failure: str | None = None  # the robot's / simulator's own failure label, if any
    info: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


@runtime_checkable
class RobotInterface(Protocol):
    """The agent's only view of a robot, simulated or real.

    ``observe()`` returns the current observation dict: ``head_rgb`` (3, H, W, 3) uint8 in
    ``HEAD_VIEWS`` order, ``wrist_rgb`` (h, w, 3) uint8, ``tactile`` (5,) reduced fingertip forces
    (N), ``proprio`` (22,) joint positions (7 arm + 15 hand), ``instruction`` (str, optional).
    ``apply(action)`` sends 22 joint-position targets for one control period and returns a
    :class:`StepFeedback`.

    Optional capabilities, used when present: ``scene_truth()`` (the planner's sim back-end),
    ``segmentation(view)`` (the sim segmenter/tracker), ``set_goal(name, final)`` (tell the
    simulator which object the current sub-task is about, for its success bookkeeping),
    ``shelf_variant`` (the shelf model used for place-aside IK), ``head_depth(view)`` (depth
    and calibration of a head camera, for goal-vector policies), ``mark(label)`` (keep the
    objects' poses at a phase boundary, for the failure analysis) and ``policy_context`` (what
    a privileged policy's ``reset`` receives, e.g. the simulator).
    """

    def observe(self) -> dict[str, Any]: ...

    def apply(self, action: np.ndarray) -> StepFeedback: ...


class SimRobot:
    """RobotInterface over ``TieredShelfGraspEnv``; optionally keeps rendered frames for video."""

    def __init__(self, env: Any, record_frames: bool = False) -> None:
        self.env = env
        self.record_frames = record_frames
        self.frames: list[np.ndarray] = []
        self._obs: dict[str, Any] | None = None
        self.info: dict[str, Any] = {}
        self.last: StepFeedback = StepFeedback()
        # Object poses (position, rotation) at reset, when each one's sub-task began, and at
        # the agent's marks (the first place-aside): the simulator's truth of what a removal
        # did to the target, and in which phase, for the failure analysis.
        self._poses_at_reset: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._poses_at_goal: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._poses_at_mark: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}

    @property
    def unwrapped(self) -> Any:
        return getattr(self.env, "unwrapped", self.env)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self._obs, self.info = self.env.reset(seed=seed, options=options)
        self.last = StepFeedback()
        self.frames = []
        self._frame()
        self._poses_at_reset = self._all_poses()
        self._poses_at_goal = {}
        self._poses_at_mark = {}
        return self._obs, self.info

    def _all_poses(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        return {i: self._pose(i) for i in range(len(self.unwrapped.world.object_body_ids))}

    def _pose(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        u = self.unwrapped
        body = u.world.object_body_ids[index]
        return u.data.xipos[body].copy(), u.data.ximat[body].reshape(3, 3).copy()

    def mark(self, label: str) -> None:
        """Keep every object's pose under ``label``; the first mark of a label wins."""
        self._poses_at_mark.setdefault(label, self._all_poses())

    def moved_before_its_subtask(self, name: str) -> tuple[float, float] | None:
        """How far (m) object ``name`` (body or name) had moved since reset when its sub-task
        began, and by how much (degrees) its own up axis had tipped; None if that sub-task
        never began."""
        index = self.unwrapped.object_index(name)
        return self._moved(index, self._poses_at_goal.get(index))

    def moved_at_mark(self, name: str, label: str) -> tuple[float, float] | None:
        """As ``moved_before_its_subtask``, at the first ``mark(label)``; None if never marked."""
        index = self.unwrapped.object_index(name)
        return self._moved(index, self._poses_at_mark.get(label, {}).get(index))

    def _moved(self, index: int, pose: tuple | None) -> tuple[float, float] | None:
        if pose is None:
            return None
        (p0, r0), (p1, r1) = self._poses_at_reset[index], pose
        tipped = np.degrees(np.arccos(np.clip(float(r0[:, 2] @ r1[:, 2]), -1.0, 1.0)))
        return float(np.linalg.norm(p1 - p0)), float(tipped)

    def observe(self) -> dict[str, Any]:
        if self._obs is None:
            raise InputError("SimRobot.observe() before reset()")
        return self._obs

    def apply(self, action: np.ndarray) -> StepFeedback:
        if self.last.done:
            raise InputError("SimRobot.apply() after the episode ended; reset() first")
        self._obs, _, terminated, truncated, info = self.env.step(np.asarray(action, np.float32))
        self.info = info
        self.last = StepFeedback(
            events=tuple(info.get("events", ())),
            shelf_contact_force=float(info.get("shelf_contact_force", 0.0)),
            terminated=bool(terminated),
            truncated=bool(truncated),
            success=bool(info.get("is_success", False)),
            failure=info.get("failure"),
            info=info,
        )
        self._frame()
        return self.last

    def _frame(self) -> None:
        if self.record_frames:
            frame = self.env.render()
            if frame is None:
                raise InputError("record_frames needs an env made with render_mode='rgb_array'")
            self.frames.append(frame)

    # optional capabilities
    def scene_truth(self) -> Any:
        return self.unwrapped.scene_truth()

    def segmentation(self, view: str) -> np.ndarray:
        obs = self.observe()
        if "head_seg" not in obs:
            raise InputError("the sim tracker needs SimConfig.render_segmentation=True")
        return obs["head_seg"][HEAD_VIEWS.index(view)]

    def head_depth(self, view: str) -> tuple[np.ndarray, Any]:
        """(depth (H, W) of head camera ``view``, its calibration) now."""
        obs = self.observe()
        if "head_depth" not in obs:
            raise InputError("a goal-vector policy needs SimConfig.render_depth=True")
        return obs["head_depth"][HEAD_VIEWS.index(view)], self.unwrapped.head_camera(view)

    def set_goal(self, name: str, final: bool) -> None:
        index = self.unwrapped.object_index(name)
        self._poses_at_goal[index] = self._pose(index)
        self.unwrapped.set_goal(name, terminate_on_success=final)

    @property
    def shelf_variant(self) -> str:
        return self.unwrapped.world.scene.shelf_variant

    @property
    def shelf_front_x(self) -> float:
        return float(self.unwrapped.cfg.shelf_front_x)

    @property
    def policy_context(self) -> Any:
        return self.unwrapped
