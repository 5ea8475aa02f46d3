"""The SpaceDex agent: plan once, then run each sub-task with a receding-horizon controller and
local recovery (paper Sec. III-A and III-D).

    robot = SimRobot(env)        # spacedex.robot_interface; or any RobotInterface (a real robot)
    robot.reset(seed=3, options={"split": "unseen"})
    agent = SpaceDexAgent(policy)                  # anything with predict_chunk(obs)
    result = agent.run(robot, seed=3)              # AgentResult: plan, sub-tasks, recoveries

Flow. The tier-aware planner is asked once (all head views in parallel) and returns ordered
sub-tasks: blockers first (``remove``), the target last (``grasp``). Every sub-task's object is
segmented from the plan's box in its view on the planning frame and tracked every frame from
then on (so a target nudged while its blocker is removed keeps its mask); the policy sees that view's mask (the other views' masks are zero) and ``view`` = its
index. Receding horizon: predict a chunk of H_a actions, execute the first ``n_action_steps``,
observe, predict again.

A removal ends when the robot reports the blocker held (lifted clear of the board for
``success_hold_s``; the simulator's ``goal_held`` event). The agent then *places it aside* with
a scripted motion, not the policy: pull the hand straight back out of the shelf at the same
height, then move it in a straight line to a release point beside the shelf (stepwise arm IK on
the robot's kinematic model with the shelf), open the hand (the object drops to the floor outside the shelf), and return to the
home arm posture. The target's grasp then starts from there.

Local recovery, without re-planning, at most ``max_regrasps`` / ``max_backoffs`` times per
sub-task, each one logged in the result:

* slip (``SlipDetector``): the reduced fingertip forces showed a hold (at least
  ``hold_min_fingers`` fingers above ``contact_force_n`` for ``hold_min_steps`` steps), and then
  the total force collapsed below ``slip_drop_ratio`` of its peak during that hold -> re-grasp:
  open the hand with the arm still, then let the policy close it again with a fresh chunk;
* shelf collision (``CollisionDetector``): the robot-shelf contact force reached
  ``backoff_force_n``, or any contact lasted ``contact_persist_steps`` steps -> back off: replay
  the arm's last ``backoff_steps`` joint positions in reverse (a path known to be free), then
  predict a fresh chunk with new sampling noise.

The detectors use only what a real robot measures (fingertip forces, a contact/force signal);
the simulator's own events decide the *outcome* of a trial, never the agent's behaviour, except
``goal_held`` as the removal-done signal, which a real adapter supplies from its own sensing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from spacedex.config import Config, check, check_range
from spacedex.data.schema import HEAD_VIEWS
from spacedex.detectors import CollisionDetector, SlipDetector
from spacedex.errors import InputError
from spacedex.robot_interface import RobotInterface, StepFeedback
from spacedex.scripted_paths import (
    N_ARM,
    carry_aside,
    home_posture,
    ik_path,
    line_home,
    open_hand,
    pullout_point,
    release_point,
    straight_line,
    with_hand,
)

# -- configuration -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AgentConfig(Config):
    planner: str = "sim"  # planner preset (spacedex.perception.config): cpu, sim, paper
    n_action_steps: int = 0  # actions executed per chunk; 0 = the policy's cfg.n_action_steps
    remove_max_steps: int = 150  # control steps one blocker removal may use before moving on
    # Slip detector (reduced tactile, N).
    contact_force_n: float = 0.05
    hold_min_fingers: int = 2
    hold_min_steps: int = 3
    # A lifted bottle settles from 6.6 N to 1.9 N (29 %) while still held (train scene 23).
    slip_drop_ratio: float = 0.2
    # Collision detector (robot-shelf contact force, N).
    backoff_force_n: float = 10.0
    contact_persist_steps: int = 4
    # Recovery budgets and motions.
    max_regrasps: int = 2
    max_backoffs: int = 3
    backoff_steps: int = 8
    regrasp_open_steps: int = 6
    # Place-aside motion for removed blockers.
    aside_pullout_x: float = 0.12  # m in front of the shelf's open face
    # Release point, world m; its y is mirrored to the side of the shelf the blocker is on.
    aside_release: tuple[float, float, float] = (0.2, -0.45, 0.55)
    aside_segment_steps: int = 20  # control steps of the joint moves (home, no IK)
    aside_step_m: float = 0.02  # Cartesian step per control step while pulling out and aside
    aside_open_steps: int = 10
    # Both off by default, as the shipped model's figures were measured: on the 19 unseen
    # trials whose removal lifted the blocker, the turn, with or without the cap, removed one
    # scripted strike (trial 56, whose wrist the IK turned by 5 rad in one step) and lost 1 to 3
    # of 6 successes to the marginal grasp after it (docs/reproduce.md, "Sixteenth run"). A
    # real arm wants both on.
    # The hand turns from its held orientation to home's along the line home (else home's
    # orientation is asked for from the line's first point).
    aside_turn_home: bool = False
    # Along the line home (place-aside and retreat) the IK's null space is pulled toward
    # home's joints, so the arm arrives on home's elbow branch and the blend home is short.
    line_home_posture: bool = False
    # rad per control step and arm joint along the place-aside's IK lines; 0 = no cap (the
    # expert's cap is 0.1).
    aside_max_joint_step: float = 0.0
    # An abandoned removal (``not_removed``) leaves the hand in the shelf, often at the
    # blocker, and the target's grasp then starts from a state no demo starts in. On, the
    # agent opens the hand, pulls it straight out of the shelf and goes home first. On the
    # shipped model's abandoned removals (18 unseen trials at policy seed 0, 11 at seed 1) it
    # won 5 trials and lost 2, and none of its retreats struck the shelf (docs/reproduce.md,
    # "Seventeenth run").
    retreat_abandoned: bool = True
    # The target's mask can be empty when its grasp starts: a blocker pushed but not lifted
    # now hides it in the planned view (unseen trials 55 and 99). On, the agent plans once more
    # on the current frames and tracks the target from the new plan's view and box; without
    # it the trial ends ``mask_lost``. Only the final sub-task: a removal that starts without
    # a mask is skipped, and the target's grasp still runs.
    relocate_lost_target: bool = True
    # Finish the lift (not in the paper; 0 = off): once the grasp site has risen this far (m)
    # since a fingertip touch began (any fingertip over ``contact_force_n`` on every step since),
    # the agent stops querying the policy and holds that arm-hand command. The policy's lift
    # swings by about 2 cm from chunk to chunk, so many trials lift the target past the 4 cm
    # success height again and again without the full second (unseen trial 2: 27 times in 175
    # steps, held by the thumb's tip and the palm). Losing every fingertip contact, a slip or
    # a shelf contact ends the hold, and the policy (and its recovery) takes over.
    hold_lift_m: float = 0.0
    # With ``hold_lift_m``, on a blocker (not in the paper): carry it out as soon as the hold
    # engages with a multi-finger hold, instead of waiting for the simulator's full second
    # lifted (``goal_held``, a signal a real robot's interface may not give). Off: on the 16
    # unseen trials whose hold engaged on a blocker it gave the target 6 to 28 more steps and
    # won none of them (docs/reproduce.md, "Twenty-second session").
    aside_on_hold: bool = False
    # Shelf guard (not in the paper): pass every arm command through ``expert.ik.ShelfGuard``,
    # which stops it short of the shelf's boards (kinematic model of the robot and the shelf).
    shelf_guard: bool = False
    # m: the arm lags its commands by a few mm near the boards; with 2 mm, 8 of 12 unseen trials
    # still struck the shelf, with 6 mm 2 (the expert's own commands come within 1.6 mm).
    shelf_guard_clearance: float = 0.006
    # rad per control step and arm joint (the expert's cap); 0 = no rate limit. Chunk seams
    # jumped up to 0.15 rad and swung the arm off the way the limit had checked.
    shelf_guard_max_step: float = 0.1
    # Control steps of the arm's measured approach to the shelf added to the clearance.
    shelf_guard_brake: float = 0.0
    # Seed of the policy's sampling noise (mixed with the episode seed and the chunk counter).
    policy_seed: int = 0

    def validate(self) -> None:
        check_range("n_action_steps", self.n_action_steps, 0)
        check_range("policy_seed", self.policy_seed, 0)
        check_range("aside_pullout_x", self.aside_pullout_x, 0.0)
        check_range("remove_max_steps", self.remove_max_steps, 1)
        check_range("contact_force_n", self.contact_force_n, 0.0)
        check_range("hold_min_fingers", self.hold_min_fingers, 1, 5)
        check_range("hold_min_steps", self.hold_min_steps, 1)
        check_range("slip_drop_ratio", self.slip_drop_ratio, 0.0, 1.0)
        check_range("backoff_force_n", self.backoff_force_n, 0.0)
        check_range("contact_persist_steps", self.contact_persist_steps, 1)
        for f in ("max_regrasps", "max_backoffs", "backoff_steps", "regrasp_open_steps"):
            check_range(f, getattr(self, f), 0)
        check_range("aside_segment_steps", self.aside_segment_steps, 1)
        check_range("aside_step_m", self.aside_step_m, 1e-3, 0.05)
        check_range("aside_open_steps", self.aside_open_steps, 1)
        check_range("aside_max_joint_step", self.aside_max_joint_step, 0.0)
        check_range("shelf_guard_clearance", self.shelf_guard_clearance, 0.0, 0.05)
        check_range("shelf_guard_max_step", self.shelf_guard_max_step, 0.0)
        check_range("shelf_guard_brake", self.shelf_guard_brake, 0.0)
        check_range("hold_lift_m", self.hold_lift_m, 0.0, 0.2)
        check(
            not self.aside_on_hold or self.hold_lift_m > 0,
            "aside_on_hold=True acts when the lift hold engages; it needs hold_lift_m > 0",
        )
        check(len(self.aside_release) == 3, f"aside_release={self.aside_release} must be (x, y, z)")


# Removal outcomes after which the blocker is out of the way (placed aside).
REMOVED = ("done", "done_at_limit", "done_on_hold")
PLACE_ASIDE_MARK = "place_aside"  # the robot's pose mark at the first place-aside


def takes_seed(policy: Any) -> bool:
    """Whether ``policy.predict_chunk`` accepts ``seed=`` (a diffusion policy's initial noise);
    scripted and state policies are deterministic and do not."""
    return "seed" in inspect.signature(policy.predict_chunk).parameters


# -- results ------------------------------------------------------------------------------------


@dataclasses.dataclass
class Recovery:
    kind: str  # "regrasp" | "backoff" | "relocate"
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
    # success | failed | mask_lost | policy_error | skipped
    outcome: str = "not_started"
    max_shelf_force: float = 0.0
    tactile_saturated_steps: int = 0
    max_lift: float = 0.0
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
    success: bool
    robot_failure: str | None  # the robot's own failure label at the end, if any
    steps: int
    wall_time_s: float
    planner_s: float
    policy_s: float
    tactile_trace: list[list[float]]  # (steps, 5) reduced forces during the final grasp
    saturated_trace: list[int]  # per step of the final grasp: fingers saturated
    lift_trace: list[float]
    touched: bool = False
    guarded_steps: int = 0  # steps whose arm command the shelf guard changed (> 1 mrad)
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["subtasks"] = [s.to_dict() for s in self.subtasks]
        out["recoveries"] = [r.to_dict() for r in self.recoveries]
        return out


class _EpisodeOver(Exception):
    """Raised inside a sub-task when the robot reports the episode finished."""


# -- the agent ----------------------------------------------------------------------------------


class SpaceDexAgent:
    """Planner + controller + local recovery on any :class:`RobotInterface`."""

    def __init__(
        self,
        policy: Any,
        cfg: AgentConfig | None = None,
        planner: Any | None = None,
        planner_cfg: Any | None = None,
    ) -> None:
        if not callable(getattr(policy, "predict_chunk", None)):
            raise InputError(
                f"policy {type(policy).__name__} has no predict_chunk(obs); expected a "
                "SpaceDexPolicy, a loaded checkpoint or the scripted expert"
            )
        self.policy = policy
        self.cfg = cfg if cfg is not None else AgentConfig()
        if planner is None:
            from spacedex.config import get_preset
            from spacedex.perception import TierAwarePlanner

            planner_cfg = planner_cfg or get_preset("planner", self.cfg.planner)
            planner = TierAwarePlanner(planner_cfg)
        self.planner = planner
        self._takes_seed = takes_seed(policy)
        # A policy with act(obs) advances its own state each step (the scripted expert's
        # predict_chunk is a side-effect-free look-ahead): step it with act, one action a time.
        self.stepwise = callable(getattr(policy, "act", None))
        pcfg = getattr(policy, "cfg", None)
        self.horizon_exec = (
            1
            if self.stepwise
            else self.cfg.n_action_steps or int(getattr(pcfg, "n_action_steps", 16))
        )
        self.n_obs_steps = int(getattr(pcfg, "n_obs_steps", 1))
        # A goal-vector policy is told, once per sub-task, what depth and the planner's mask
        # say of its goal (spacedex.perception.goal).
        self.needs_goal = bool(getattr(pcfg, "goal_vector", False))
        self.goal_shelf = bool(getattr(pcfg, "goal_shelf", False))
        self._goal: np.ndarray | None = None
        self._ik: Any | None = None
        self._ik_variant: str | None = None
        self._fk: Any | None = None  # a shelf-free ArmIK for forward kinematics
        self._guards: dict[str, Any] = {}
        self.last_plan: Any | None = None

    # -- public ---------------------------------------------------------------------------
    def run(
        self,
        robot: RobotInterface,
        instruction: str | None = None,
        seed: int = 0,
        on_step: Callable[[dict[str, Any], StepFeedback], None] | None = None,
    ) -> AgentResult:
        """One episode: plan, run every sub-task, return what happened (never raises on a
        failed grasp; bad inputs still raise ``InputError``)."""
        t0 = time.perf_counter()
        obs = robot.observe()
        instruction = instruction or obs.get("instruction")
        if not instruction:
            raise InputError("no instruction given and the observation has none")
        self._robot, self._on_step, self._seed = robot, on_step, int(seed)
        self._instruction, self._replan_s = instruction, 0.0
        self._steps, self._chunks_total, self._policy_s = 0, 0, 0.0
        self._last_action = np.asarray(obs["proprio"], np.float64).copy()
        self._arm_history: deque[np.ndarray] = deque(maxlen=max(self.cfg.backoff_steps, 1) + 1)
        self._recoveries: list[Recovery] = []
        self._frames: deque[dict[str, Any]] = deque(maxlen=self.n_obs_steps)
        self._trace: list[list[float]] = []
        self._sat: list[int] = []
        self._lift: list[float] = []
        self._touched = False
        self._feedback = StepFeedback()
        self._trackers: list[_MaskFeed | None] = []
        self._current = 0
        self._guard = self._shelf_guard(robot) if self.cfg.shelf_guard else None
        self._guarded_steps = 0

        plan, planner_s, error = self._plan(robot, instruction, obs)
        self.last_plan = plan  # the Plan / TargetNotVisible object, for overlays; None on error
        result = AgentResult(
            instruction=instruction,
            plan=plan.to_dict() if hasattr(plan, "to_dict") else {"type": "error", "error": error},
            chosen_view=getattr(plan, "view", None),
            subtasks=[],
            recoveries=self._recoveries,
            success=False,
            robot_failure=None,
            steps=0,
            wall_time_s=0.0,
            planner_s=planner_s,
            policy_s=0.0,
            tactile_trace=self._trace,
            saturated_trace=self._sat,
            lift_trace=self._lift,
            error=error,
        )
        subtasks = list(getattr(plan, "subtasks", ()))
        result.subtasks = [SubTaskResult(s.kind, s.object, s.view) for s in subtasks]
        # Every sub-task's object is segmented from its box on the planning frame and tracked
        # from then on, so a target nudged while its blocker is removed keeps its mask.
        self._trackers = [self._start_tracker(t, HEAD_VIEWS.index(t.view)) for t in subtasks]
        try:
            for i, (task, res) in enumerate(zip(subtasks, result.subtasks, strict=True)):
                self._run_subtask(i, task, res, final=i == len(subtasks) - 1)
        except _EpisodeOver:
            pass
        for res in result.subtasks:
            if res.outcome == "not_started":
                res.outcome = "skipped"
        fb = self._feedback
        result.success = bool(fb.success)
        result.robot_failure = fb.failure
        result.steps = self._steps
        result.policy_s = self._policy_s
        result.planner_s += self._replan_s
        result.touched = self._touched
        result.guarded_steps = self._guarded_steps
        result.wall_time_s = time.perf_counter() - t0
        return result

    # -- planning -------------------------------------------------------------------------
    def _plan(
        self, robot: RobotInterface, instruction: str, obs: dict
    ) -> tuple[Any, float, str | None]:
        from spacedex.perception import PlannerError

        t0 = time.perf_counter()
        images = {v: np.asarray(obs["head_rgb"][i]) for i, v in enumerate(HEAD_VIEWS)}
        truth = None
        if getattr(self.planner.cfg, "backend", None) == "sim":
            if not hasattr(robot, "scene_truth"):
                raise InputError("the sim planner back-end needs a robot with scene_truth()")
            truth = robot.scene_truth()
        self.planner.reseed(self._seed)
        try:
            plan = self.planner.plan(instruction, images, truth)
        except PlannerError as e:
            return None, time.perf_counter() - t0, f"planner error: {e}"
        return plan, time.perf_counter() - t0, None

    # -- one sub-task ---------------------------------------------------------------------
    def _run_subtask(self, i: int, task: Any, res: SubTaskResult, final: bool) -> None:
        robot, cfg = self._robot, self.cfg
        if hasattr(robot, "set_goal"):
            robot.set_goal(task.object, final)
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            t0 = time.perf_counter()
            try:
                reset(getattr(robot, "policy_context", robot))
            except InputError as e:  # e.g. the scripted expert found no reachable grasp
                res.outcome = "policy_error"
                res.error = str(e)
                return
            finally:
                self._policy_s += time.perf_counter() - t0  # a planning expert spends it here
        self._current = i
        tracker = self._trackers[i]
        if final and cfg.relocate_lost_target and (tracker is None or not tracker.mask.any()):
            task = self._relocate(i, task, res)
            tracker = self._trackers[i]
        view_index = HEAD_VIEWS.index(task.view)
        if tracker is None:
            res.outcome = "mask_lost"
            return
        if self.needs_goal:
            self._goal = self._measure_goal(tracker, task)
            if self._goal is None:
                res.outcome = "mask_lost"
                return
        slip = SlipDetector(
            cfg.contact_force_n, cfg.hold_min_fingers, cfg.hold_min_steps, cfg.slip_drop_ratio
        )
        hit = CollisionDetector(cfg.backoff_force_n, cfg.contact_persist_steps)
        regrasps = backoffs = 0
        start = self._steps
        self._frames.clear()
        res.outcome = "running"
        held: np.ndarray | None = None  # the command held once the lift is done
        hold_z: float | None = None  # grasp-site height where the current hold began
        while True:
            if not final and self._steps - start >= cfg.remove_max_steps:
                # Out of time with the blocker in hand (a multi-finger hold that has not yet
                # lasted the simulator's full second): carry it out anyway, so the target's
                # grasp starts from home as in the demos, not with the blocker in the hand.
                # The expert itself needs more than 150 steps for 21 % of its removals.
                if slip.held and slip.hold_run > 0:
                    res.outcome = "done_at_limit"
                    self._place_aside(res)
                else:
                    res.outcome = "not_removed"
                    if cfg.retreat_abandoned:
                        self._retreat(res)
                return
            if held is not None:
                chunk = np.repeat(held[None], self.horizon_exec, axis=0)
            else:
                chunk = self._predict(tracker, view_index, task)
                res.chunks += 1
            for action in chunk[: self.horizon_exec]:
                fb = self._apply(action, res, record=final)
                if fb.done:
                    res.outcome = "success" if fb.success else "failed"
                    raise _EpisodeOver
                if not final and "goal_held" in fb.events:
                    res.outcome = "done"
                    self._place_aside(res)
                    return
                obs = self._robot.observe()
                slipped = slip.update(obs["tactile"])
                collided = hit.update(fb.shelf_contact_force, fb.events)
                if cfg.hold_lift_m > 0:
                    if slipped or collided or slip.fingers == 0:
                        dropped = held is not None and not (slipped or collided)
                        held = hold_z = None
                        if dropped:
                            break  # back to the policy
                    elif held is None:
                        z = self._site_height(obs["proprio"])
                        hold_z = z if hold_z is None else hold_z  # where this touch began
                        if z - hold_z >= cfg.hold_lift_m:  # lifted: hold this command
                            held, res.lift_held_from = np.asarray(action).copy(), self._steps
                            if not final and cfg.aside_on_hold and slip.held:
                                res.outcome = "done_on_hold"
                                self._place_aside(res)
                                return
                            break
                if collided and backoffs < cfg.max_backoffs:
                    backoffs += 1
                    self._recover("backoff", i, task, res, {"shelf_force": fb.shelf_contact_force})
                    slip.reset()
                    break
                if slipped and regrasps < cfg.max_regrasps:
                    regrasps += 1
                    self._recover(
                        "regrasp",
                        i,
                        task,
                        res,
                        {"peak_force": slip.slip_peak, "total": slip.slip_total},
                    )
                    hit.reset()
                    break
                if not final and self._steps - start >= cfg.remove_max_steps:
                    break

    def _site_height(self, proprio: np.ndarray) -> float:
        """Grasp-site height (m) of the measured joints, by the robot model's kinematics."""
        if self._fk is None:
            from spacedex.expert.ik import ArmIK

            self._fk = ArmIK(None, getattr(getattr(self._robot, "unwrapped", None), "cfg", None))
        return float(self._fk.site_poses(np.asarray(proprio, np.float64))[0][2])

    def _relocate(self, i: int, task: Any, res: SubTaskResult) -> Any:
        """Plan again on the current frames and track ``task.object`` from the new plan's box
        for it. Returns the sub-task with that view and box, or ``task`` unchanged (its tracker
        too) when the new plan has no box for the object or its box segments nothing."""
        plan, planner_s, _ = self._plan(self._robot, self._instruction, self._robot.observe())
        self._replan_s += planner_s
        found = next((t for t in getattr(plan, "subtasks", ()) if t.object == task.object), None)
        tracker = (
            None if found is None else self._start_tracker(found, HEAD_VIEWS.index(found.view))
        )
        trigger = {"found": float(tracker is not None), "planner_s": planner_s}
        self._recoveries.append(Recovery("relocate", i, task.object, self._steps, trigger))
        if tracker is None:
            return task
        self._trackers[i] = tracker
        res.view = found.view
        return dataclasses.replace(task, view=found.view, box=found.box)

    def _start_tracker(self, task: Any, view_index: int) -> _MaskFeed | None:
        seg_fn = None
        if hasattr(self._robot, "segmentation"):
            robot, view = self._robot, task.view

            def seg_fn() -> np.ndarray:
                return robot.segmentation(view)

        feed = _MaskFeed(self.planner.cfg.masks, seg_fn, self._robot, view_index)
        try:
            feed.start(task.box)
        except InputError:
            return None  # the box no longer covers the object (moved, hidden): nothing to track
        return feed

    def _measure_goal(self, tracker: _MaskFeed, task: Any) -> np.ndarray | None:
        """The goal vector of the tracker's first mask on the view's depth; None if empty."""
        from spacedex.perception.goal import goal_vector

        if not hasattr(self._robot, "head_depth"):
            raise InputError("a goal-vector policy needs a robot with head_depth(view)")
        shelf = None
        if self.goal_shelf:
            variant = _shelf_variant(self._robot, "a goal_shelf policy")
            shelf = (variant, _shelf_front_x(self._robot))
        depth, camera = self._robot.head_depth(task.view)
        if not np.asarray(tracker.mask).any():
            return None
        return goal_vector(depth, tracker.mask, camera, task.object, shelf=shelf)

    def _predict(self, tracker: _MaskFeed, view_index: int, task: Any) -> np.ndarray:
        obs = self._robot.observe()
        head_mask = np.zeros(np.asarray(obs["head_rgb"]).shape[:3], np.uint8)
        head_mask[view_index] = tracker.mask
        frame = {
            "head_rgb": obs["head_rgb"],
            "head_mask": head_mask,
            "wrist_rgb": obs["wrist_rgb"],
            "tactile": np.asarray(obs["tactile"], np.float32),
            "proprio": np.asarray(obs["proprio"], np.float32),
        }
        if self.needs_goal:
            frame["goal"] = self._goal
        self._frames.append(frame)
        if self.n_obs_steps > 1:
            frames = list(self._frames)
            frames = [frames[0]] * (self.n_obs_steps - len(frames)) + frames  # pad oldest
            pobs = {k: np.stack([f[k] for f in frames]) for k in frame}
        else:
            pobs = dict(frame)
        pobs["view"] = view_index
        pobs["instruction"] = task.instruction or f"grasp the {task.object}"
        t0 = time.perf_counter()
        if self.stepwise:
            chunk = np.asarray(self.policy.act(pobs))[None]
        elif self._takes_seed:
            seed = (self.cfg.policy_seed * 1_000_003 + self._seed * 7919 + self._chunks_total) % (
                2**31 - 1
            )
            chunk = self.policy.predict_chunk(pobs, seed=seed)
        else:
            chunk = self.policy.predict_chunk(pobs)
        self._policy_s += time.perf_counter() - t0
        self._chunks_total += 1
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 2 or chunk.shape[1] != len(self._last_action) or len(chunk) == 0:
            raise InputError(
                f"policy returned a chunk of shape {chunk.shape}; expected (H, {len(self._last_action)})"
            )
        return chunk

    # -- low-level stepping ---------------------------------------------------------------
    def _apply(self, action: np.ndarray, res: SubTaskResult, record: bool) -> StepFeedback:
        action = np.asarray(action, np.float64)
        proprio = np.asarray(self._robot.observe()["proprio"], np.float64)
        if self._guard is not None:
            guarded = self._guard.filter(action, proprio)
            self._guarded_steps += int(np.abs(guarded[:N_ARM] - action[:N_ARM]).max() > 1e-3)
            action = guarded
        self._arm_history.append(proprio[:N_ARM])
        fb = self._robot.apply(action)
        for tracker in self._trackers[self._current :]:  # the current and pending sub-tasks
            if tracker is not None:
                tracker.step()
        self._last_action = action.copy()
        self._steps += 1
        res.steps += 1
        self._feedback = fb
        res.max_shelf_force = max(res.max_shelf_force, fb.shelf_contact_force)
        info = fb.info
        sat = info.get("tactile_saturated")
        n_sat = int(np.sum(sat)) if sat is not None else 0
        res.tactile_saturated_steps += int(n_sat > 0)
        lift = float(info.get("goal_lift", 0.0))
        res.max_lift = max(res.max_lift, lift)
        if record:
            obs = self._robot.observe()
            self._trace.append([round(float(x), 5) for x in np.asarray(obs["tactile"]).reshape(-1)])
            self._sat.append(n_sat)
            self._lift.append(round(lift, 5))
            self._touched |= bool(info.get("goal_touched", False))
        if self._on_step is not None:
            self._on_step(self._robot.observe(), fb)
        return fb

    def _move(self, q_to: np.ndarray, steps: int, res: SubTaskResult, record: bool) -> None:
        """Cosine-blended joint motion from the last command to ``q_to``, in ``steps`` control
        steps or as many more as the shelf guard's rate limit needs."""
        q_from = self._last_action.copy()
        cap = self.cfg.shelf_guard_max_step if self._guard is not None else 0.0
        if cap > 0:
            # A cosine blend peaks at pi/2 times its mean speed. Faster than the cap, the guard
            # clipped it and the move ended short: the place-aside's and the retreat's blends
            # home left the arm up to 3.4 rad from home, where no demo of the target starts.
            jump = float(np.abs(q_to[:N_ARM] - q_from[:N_ARM]).max())
            steps = max(steps, int(np.ceil(0.5 * np.pi * jump / cap - 1e-9)))
        for s in range(1, steps + 1):
            u = 0.5 - 0.5 * np.cos(np.pi * s / steps)
            self._step_to((1 - u) * q_from + u * q_to, res, record)

    def _step_to(self, q: np.ndarray, res: SubTaskResult, record: bool) -> None:
        fb = self._apply(q, res, record)
        if fb.done:
            res.outcome = "success" if fb.success else "failed"
            raise _EpisodeOver

    def _recover(
        self, kind: str, i: int, task: Any, res: SubTaskResult, trigger: dict[str, float]
    ) -> None:
        rec = Recovery(kind, i, task.object, self._steps, {k: float(v) for k, v in trigger.items()})
        self._recoveries.append(rec)
        before = self._steps
        final = task.kind == "grasp"
        if kind == "backoff":
            # Reverse the recent arm path (free of the shelf a moment ago); the hand keeps its pose.
            for arm in list(self._arm_history)[::-1]:
                q = self._last_action.copy()
                q[:N_ARM] = arm
                fb = self._apply(q, res, final)
                if fb.done:
                    res.outcome = "success" if fb.success else "failed"
                    rec.steps_used = self._steps - before
                    raise _EpisodeOver
        else:
            q = self._last_action.copy()
            q[N_ARM:] = open_hand(len(q))
            q[:N_ARM] = np.asarray(self._robot.observe()["proprio"], np.float64)[:N_ARM]
            try:
                self._move(q, max(self.cfg.regrasp_open_steps, 1), res, final)
            finally:
                rec.steps_used = self._steps - before
        rec.steps_used = self._steps - before
        self._arm_history.clear()

    # -- place aside ----------------------------------------------------------------------
    def _place_aside(self, res: SubTaskResult) -> None:
        """Pull the held blocker straight out, swing beside the shelf, release, go home."""
        mark = getattr(self._robot, "mark", None)
        if callable(mark):  # what the blocker's grasp did to the target, apart from the carry
            mark(PLACE_ASIDE_MARK)
        with self._scripted(res, "aside_failed"):
            self._scripted_place_aside(res)

    @contextlib.contextmanager
    def _scripted(self, res: SubTaskResult, outcome: str):
        """A scripted motion: a trial that ends during it is ``outcome``, told apart from the
        policy's own ``failed``; its steps are counted in ``res.scripted_steps``."""
        start = self._steps
        try:
            yield
        except _EpisodeOver:
            if res.outcome == "failed":
                res.outcome = outcome
            raise
        finally:
            res.scripted_steps += self._steps - start

    def _scripted_place_aside(self, res: SubTaskResult) -> None:
        cfg, robot = self.cfg, self._robot
        q_now = self._last_action.copy()
        ik = self._arm_ik(robot)
        if ik is not None:
            pos, rot = ik.site_poses(np.asarray(robot.observe()["proprio"], np.float64))
            out = pullout_point(pos, _shelf_front_x(robot), cfg.aside_pullout_x)
            release = release_point(cfg.aside_release, pos)
            waypoints = carry_aside(ik, q_now, pos, rot, out, release, cfg.aside_step_m)
        else:
            waypoints = [with_hand(home_posture(len(q_now)), q_now[N_ARM:])]
        self._follow(waypoints, res)
        opened = with_hand(waypoints[-1], open_hand(len(q_now)))
        self._move(opened, cfg.aside_open_steps, res, record=False)
        if ik is not None:
            home = line_home(
                ik,
                opened,
                release,
                rot,
                cfg.aside_step_m,
                cfg.aside_turn_home,
                cfg.line_home_posture,
            )
            self._follow(home, res)
        self._blend_home(res)

    def _blend_home(self, res: SubTaskResult) -> None:
        # A joint blend, not a Cartesian path, so the cap does not apply: capped, trial 69's
        # 2.6 rad blend from another elbow branch would take 41 steps instead of 20.
        home = home_posture(len(self._last_action))
        self._move(home, self.cfg.aside_segment_steps, res, record=False)

    def _retreat(self, res: SubTaskResult) -> None:
        """After an abandoned removal: open the hand where the arm is, pull it straight out of
        the shelf, go home, so the target's grasp starts where its demos start."""
        cfg, robot = self.cfg, self._robot
        measured = np.asarray(robot.observe()["proprio"], np.float64)
        opened = with_hand(measured, open_hand(len(measured)))
        with self._scripted(res, "retreat_failed"):
            self._move(opened, max(cfg.regrasp_open_steps, 1), res, record=False)
            ik = self._arm_ik(robot)
            if ik is not None:
                pos, rot = ik.site_poses(opened)
                out = pullout_point(pos, _shelf_front_x(robot), cfg.aside_pullout_x)
                path = ik_path(ik, opened, straight_line(pos, out, cfg.aside_step_m), rot)
                # Always turning: 12 cm out, the fingertips are still at the boards' front
                # edges, and a wrist turned at once struck them (unseen trial 0).
                path += line_home(
                    ik, path[-1], out, rot, cfg.aside_step_m, True, cfg.line_home_posture
                )
                self._follow(path, res)
            self._blend_home(res)

    def _follow(self, waypoints: list[np.ndarray], res: SubTaskResult) -> None:
        for q in waypoints:
            self._move_capped(q, res)

    def _move_capped(self, q_to: np.ndarray, res: SubTaskResult) -> None:
        """A straight joint move to ``q_to`` in as many control steps as keep every arm joint
        within ``aside_max_joint_step`` per step (one step if it already is, or with no cap)."""
        q_from, cap = self._last_action.copy(), self.cfg.aside_max_joint_step
        jump = float(np.abs(q_to[:N_ARM] - q_from[:N_ARM]).max())
        steps = max(1, int(np.ceil(jump / cap - 1e-9))) if cap > 0 else 1
        for s in range(1, steps + 1):
            self._step_to(q_from + (q_to - q_from) * (s / steps), res, record=False)

    def _shelf_guard(self, robot: Any) -> Any:
        variant = _shelf_variant(robot, "shelf_guard=True")
        if variant not in self._guards:
            from spacedex.expert.ik import ShelfGuard

            cfg = getattr(getattr(robot, "unwrapped", None), "cfg", None)
            self._guards[variant] = ShelfGuard(
                variant,
                cfg,
                clearance=self.cfg.shelf_guard_clearance,
                max_step=self.cfg.shelf_guard_max_step or None,
                brake=self.cfg.shelf_guard_brake,
            )
        guard = self._guards[variant]
        guard.reset(np.asarray(robot.observe()["proprio"], np.float64))
        return guard

    def _arm_ik(self, robot: Any) -> Any | None:
        variant = getattr(robot, "shelf_variant", None)
        if variant is None:
            return None
        if self._ik is None or self._ik_variant != variant:
            from spacedex.expert.ik import ArmIK

            cfg = getattr(getattr(robot, "unwrapped", None), "cfg", None)
            self._ik, self._ik_variant = ArmIK(variant, cfg), variant
        return self._ik


class _MaskFeed:
    """Segment once from the box, then track every frame on one view; ``mask`` is (H, W) 0/1.

    A tracker whose ``track`` reads only the current frame (``frame_by_frame = False``, the sim
    tracker) is asked only when the mask is read: the same mask, without rendering the frames
    in between. Any other tracker sees every frame, as a video tracker needs.
    """

    def __init__(self, mask_cfg: Any, seg_fn: Any, robot: Any, view_index: int) -> None:
        from spacedex.perception import TargetMaskStream

        self.stream = TargetMaskStream.from_config(mask_cfg, seg_fn=seg_fn)
        self.robot, self.view_index = robot, view_index
        self._mask = np.zeros(1, np.uint8)
        self._behind = False  # frames have passed since the mask was last tracked

    def _image(self) -> np.ndarray:
        return np.asarray(self.robot.observe()["head_rgb"][self.view_index])

    def start(self, box: Sequence[float]) -> None:
        image = self._image()
        mask = self.stream.segmenter.segment(image, tuple(box))
        if not mask.any():
            raise InputError(f"segmenting box {tuple(box)} gave an empty mask")
        self.stream.tracker.start(image, mask)
        self._mask, self._behind = mask.astype(np.uint8), False

    def step(self) -> None:
        self._behind = True
        if getattr(self.stream.tracker, "frame_by_frame", True):
            self._track()

    @property
    def mask(self) -> np.ndarray:
        if self._behind:
            self._track()
        return self._mask

    def _track(self) -> None:
        self._mask = np.asarray(self.stream.tracker.track(self._image())).astype(np.uint8)
        self._behind = False


def _shelf_variant(robot: Any, needed_by: str) -> str:
    """The robot's shelf model; ``needed_by`` names what cannot run without it."""
    variant = getattr(robot, "shelf_variant", None)
    if variant is None:
        raise InputError(
            f"{needed_by} needs a robot that reports its shelf_variant; "
            f"{type(robot).__name__} does not"
        )
    return variant


def _shelf_front_x(robot: Any) -> float:
    """x of the shelf's open face (the simulator's default where the robot does not say)."""
    return float(getattr(robot, "shelf_front_x", 0.38))
