"""The agent's boundary to a robot: ``RobotInterface``, what any robot, simulated or real, offers,
and ``StepFeedback``, what it reports after each action. Nothing here carries the simulator's
truth: the simulator's adapter (``spacedex.evaluation.sim_robot.SimRobot``) implements the same
two methods, and its truth stays on the evaluator's side."""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import numpy as np

# What a robot's observe() holds: the keys a real robot's sensors and calibration give.
SENSED_KEYS = (
    "head_rgb",  # (3, H, W, 3) uint8 in HEAD_VIEWS order
    "wrist_rgb",  # (h, w, 3) uint8
    "tactile",  # (5,) reduced fingertip forces, N
    "tactile_raw",  # (60,) taxel forces, N
    "tactile_saturated",  # (5,) the sensors' own saturation flags
    "proprio",  # (22,) joint positions, rad (7 arm + 15 hand)
    "qvel",  # (22,) joint velocities, rad/s
    "effort",  # (22,) joint efforts (MuJoCo's actuator forces; a real arm's torques/currents)
    "instruction",  # str
)


@dataclasses.dataclass(frozen=True)
class StepFeedback:
    """What the robot reports after one action: only whether the episode was stopped (by the
    operator, or in simulation by the evaluator: the trial's budget ran out or it was
    judged). How it went is never reported to the agent."""

    done: bool = False


@runtime_checkable
class RobotInterface(Protocol):
    """The agent's only view of a robot, simulated or real.

    ``observe()`` returns the current observation dict with ``SENSED_KEYS`` (``head_rgb``,
    ``wrist_rgb``, ``tactile``, ``proprio`` and ``effort`` at least). ``apply(action)`` sends 22
    joint-position targets for one control period and returns a :class:`StepFeedback`.
    Optionally ``mark(label)``: the agent announces a phase (a sub-task's start, a
    place-aside), for the evaluator's bookkeeping; nothing comes back.
    """

    def observe(self) -> dict[str, Any]: ...

    def apply(self, action: np.ndarray) -> StepFeedback: ...
