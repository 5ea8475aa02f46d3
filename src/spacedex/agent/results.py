"""What one episode of the agent did: sub-tasks, recoveries, timings (``AgentResult``)."""

from __future__ import annotations

import dataclasses
from typing import Any


@dataclasses.dataclass
class Recovery:
    kind: str  # "regrasp" | "backoff" | "relocate" | "reobserve"
    subtask: int
    object: str
    step: int  # robot step at detection
    trigger: dict[str, float]
    steps_used: int = 0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class SubTaskResult:
    kind: str
    object: str
    view: str
    steps: int = 0
    chunks: int = 0
    # done | done_at_limit (held when the removal budget ran out, then placed aside) |
    # done_on_hold (lifted and held, placed aside at once: ``aside_on_hold``) |
    # not_removed | aside_failed (the episode ended during the scripted place-aside) |
    # retreat_failed (it ended during the retreat from an abandoned removal) |
    # ended (the episode was stopped during it: the evaluator judges how) | mask_lost |
    # policy_error | skipped
    outcome: str = "not_started"
    first_step: int = 0  # the episode's step count when this sub-task began
    tactile_saturated_steps: int = 0
    # Robot step from which the agent held the lift's command (``hold_lift_m``); None: never.
    lift_held_from: int | None = None
    # Control steps of this sub-task's scripted motion (the place-aside or the retreat), which
    # come out of the trial's budget as the policy's do.
    scripted_steps: int = 0
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class AgentResult:
    instruction: str
    plan: dict[str, Any]  # Plan.to_dict() or TargetNotVisible.to_dict() or {"type": "error"}
    chosen_view: str | None
    subtasks: list[SubTaskResult]
    recoveries: list[Recovery]
    steps: int
    wall_time_s: float
    planner_s: float
    policy_s: float
    tactile_trace: list[list[float]]  # (steps, 5) reduced forces during the final grasp
    saturated_trace: list[int]  # per step of the final grasp: fingers saturated
    oracles: tuple[str, ...] = ()  # the simulator's truth the agent used (agent.oracles)
    guarded_steps: int = 0  # steps whose arm command the shelf guard changed (> 1 mrad)
    # The shelf measured from head depth (shelf_description="estimated"): its description and
    # the points behind each part; None with any other description.
    shelf_estimate: dict[str, Any] | None = None
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["subtasks"] = [s.to_dict() for s in self.subtasks]
        out["recoveries"] = [r.to_dict() for r in self.recoveries]
        return out


class EpisodeOver(Exception):
    """Raised inside a sub-task when the robot reports the episode stopped."""
