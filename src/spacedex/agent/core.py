"""``SpaceDexAgent``: plan once, then run each sub-task with a receding-horizon controller and
local recovery, on what a real robot senses (see the package docstring)."""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Callable
from itertools import islice
from typing import Any

import numpy as np

from spacedex.agent.async_chunks import async_chunks
from spacedex.agent.config import AgentConfig, takes_seed
from spacedex.agent.masks import MaskFeed
from spacedex.agent.motions import MotionsMixin
from spacedex.agent.oracles import Oracles, PrivilegeError
from spacedex.agent.policy_inputs import PolicyInputsMixin
from spacedex.agent.results import AgentResult, EpisodeOver, Recovery, SubTaskResult
from spacedex.agent.shelf import ShelfKnowledge
from spacedex.agent.signals import CollisionSignal, RemovalSignal
from spacedex.data.schema import HEAD_VIEWS
from spacedex.detectors import SlipDetector
from spacedex.errors import InputError
from spacedex.robot_interface import RobotInterface, StepFeedback
from spacedex.scripted_paths import N_ARM


def oracles_needed(planner_cfg: Any, policy_cfg: Any, privileged: bool) -> tuple[str, ...]:
    """The oracles an agent with these parts cannot run without: the sim planner, the sim
    masks, a goal-vector policy's shelf fields, and a privileged controller's scene. A
    goal-vector policy's depth is the robot's own (its depth camera, ``head_depth``); oracle
    "depth" only swaps in the renderer's exact depth."""
    need = []
    if getattr(planner_cfg, "backend", None) == "sim":
        need.append("planner")
    masks = getattr(planner_cfg, "masks", None)
    if masks is not None and "sim" in (masks.segmenter, masks.tracker):
        need.append("masks")
    if getattr(policy_cfg, "goal_shelf", False):
        need.append("shelf")
    if privileged:
        need.append("policy")
    return tuple(need)


def check_oracles(needed: tuple[str, ...], enabled: tuple[str, ...]) -> None:
    missing = [n for n in needed if n not in enabled]
    if missing:
        raise PrivilegeError(
            f"this agent needs the oracle(s) {missing} (its planner, masks or controller read "
            f"the simulator's truth) but oracles={list(enabled)}; switch them on by name "
            "(--oracles), or use components that run on the robot's own sensing"
        )


class SpaceDexAgent(MotionsMixin, PolicyInputsMixin):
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
        self.last_plan: Any | None = None

    def required_oracles(self) -> tuple[str, ...]:
        """The oracles this agent's parts cannot run without (checked before a trial)."""
        privileged = callable(getattr(self.policy, "reset", None))
        return oracles_needed(self.planner.cfg, getattr(self.policy, "cfg", None), privileged)

    def check_oracles(self) -> None:
        check_oracles(self.required_oracles(), self.cfg.oracles)

    # -- public ---------------------------------------------------------------------------
    def run(
        self,
        robot: RobotInterface,
        instruction: str | None = None,
        seed: int = 0,
        on_step: Callable[[dict[str, Any], StepFeedback], None] | None = None,
        oracles: Oracles | None = None,
    ) -> AgentResult:
        """One episode: plan, run every sub-task, return what happened (never raises on a
        failed grasp; bad inputs still raise ``InputError``). ``oracles`` lends the parts of
        the simulator's truth that ``cfg.oracles`` names; without it the agent has none."""
        self.check_oracles()
        self._async = async_chunks(self) if self.cfg.async_inference else None
        t0 = time.perf_counter()
        obs = robot.observe()
        instruction = instruction or obs.get("instruction")
        if not instruction:
            raise InputError("no instruction given and the observation has none")
        self._robot, self._on_step, self._seed = robot, on_step, int(seed)
        self._oracles = oracles if oracles is not None else Oracles(())
        self._instruction, self._replan_s = instruction, 0.0
        self._steps, self._chunks_total, self._policy_s = 0, 0, 0.0
        self._last_action = np.asarray(obs["proprio"], np.float64).copy()
        self._arm_history: deque[np.ndarray] = deque(maxlen=max(self.cfg.backoff_steps, 1) + 1)
        self._recoveries: list[Recovery] = []
        self._frames: deque[dict[str, Any]] = deque(maxlen=self.n_obs_steps)
        self._trace: list[list[float]] = []
        self._sat: list[int] = []
        self._trackers: list[MaskFeed | None] = []
        self._current = 0
        self._shelf = ShelfKnowledge(
            self.cfg.shelf_description,
            self._oracles,
            {
                "clearance": self.cfg.shelf_guard_clearance,
                "max_step": self.cfg.shelf_guard_max_step or None,
                "brake": self.cfg.shelf_guard_brake,
            },
        )
        if self._shelf.estimated:  # measured while the arm is home, out of the cameras' way
            self._shelf.measure(obs.get("head_depth"), [robot.camera(v) for v in HEAD_VIEWS])
        self._guard = self._shelf.guard(obs["proprio"]) if self.cfg.shelf_guard else None
        self._guarded_steps = 0

        plan, planner_s, error = self._plan(instruction, obs)
        self.last_plan = plan  # the Plan / TargetNotVisible object, for overlays; None on error
        result = AgentResult(
            instruction=instruction,
            plan=plan.to_dict() if hasattr(plan, "to_dict") else {"type": "error", "error": error},
            chosen_view=getattr(plan, "view", None),
            subtasks=[],
            recoveries=self._recoveries,
            steps=0,
            wall_time_s=0.0,
            planner_s=planner_s,
            policy_s=0.0,
            tactile_trace=self._trace,
            saturated_trace=self._sat,
            oracles=tuple(self.cfg.oracles),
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
        except EpisodeOver:
            pass
        finally:
            if self._async is not None:
                self._async.close()
                self._policy_s += self._async.policy_s
        for res in result.subtasks:
            if res.outcome == "not_started":
                res.outcome = "skipped"
        result.steps = self._steps
        result.policy_s = self._policy_s
        result.planner_s += self._replan_s
        result.guarded_steps = self._guarded_steps
        result.shelf_estimate = self._shelf.report
        result.wall_time_s = time.perf_counter() - t0
        return result

    # -- planning -------------------------------------------------------------------------
    def _plan(self, instruction: str, obs: dict) -> tuple[Any, float, str | None]:
        from spacedex.perception import PlannerError

        t0 = time.perf_counter()
        images = {v: np.asarray(obs["head_rgb"][i]) for i, v in enumerate(HEAD_VIEWS)}
        truth = None
        if getattr(self.planner.cfg, "backend", None) == "sim":
            truth = self._oracles.get("planner", "the scene's objects for the sim planner")
        self.planner.reseed(self._seed)
        try:
            plan = self.planner.plan(instruction, images, truth)
        except PlannerError as e:
            return None, time.perf_counter() - t0, f"planner error: {e}"
        return plan, time.perf_counter() - t0, None

    # -- one sub-task ---------------------------------------------------------------------
    def _run_subtask(self, i: int, task: Any, res: SubTaskResult, final: bool) -> None:
        robot, cfg = self._robot, self.cfg
        res.first_step = self._steps
        mark = getattr(robot, "mark", None)
        if callable(mark):  # the evaluator's phase bookkeeping; nothing comes back
            mark(f"subtask_{i}")
        self._current = i
        tracker = self._trackers[i]
        if final and i > 0 and cfg.reobserve_target:
            task = self._relocate(i, task, res, "reobserve")
            tracker = self._trackers[i]
        if final and cfg.relocate_lost_target and (tracker is None or not tracker.mask.any()):
            task = self._relocate(i, task, res)
            tracker = self._trackers[i]
        view_index = HEAD_VIEWS.index(task.view)
        if tracker is None:
            res.outcome = "mask_lost"
            return
        if self.needs_goal:
            self._goal = self._measure_goal(tracker, task, res)
            if self._goal is None:
                res.outcome = "mask_lost"
                return
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            t0 = time.perf_counter()
            try:
                # A privileged controller is given the scene, its goal the object the agent's
                # mask covers: the planner's names never reach the simulator.
                what = "the scene for a privileged controller"
                reset(self._oracles.get("policy", what, task.view, tracker.mask))
            except InputError as e:  # e.g. the scripted expert found no reachable grasp
                res.outcome = "policy_error"
                res.error = str(e)
                return
            finally:
                self._policy_s += time.perf_counter() - t0  # a planning expert spends it here
        slip = SlipDetector(
            cfg.contact_force_n, cfg.hold_min_fingers, cfg.hold_min_steps, cfg.slip_drop_ratio
        )
        hit = CollisionSignal(cfg, self._oracles)
        removal = (
            None
            if final
            else RemovalSignal(cfg, self._oracles, self._shelf, lambda: (task.view, tracker.mask))
        )
        regrasps = backoffs = 0
        start = self._steps
        self._frames.clear()
        res.outcome = "running"
        held: np.ndarray | None = None  # the command held once the lift is done
        hold_z: float | None = None  # grasp-site height where the current hold began
        while True:
            if not final and self._steps - start >= cfg.remove_max_steps:
                # Out of time with the blocker in hand (a multi-finger hold that has not yet
                # lasted a full second): carry it out anyway, so the target's grasp starts
                # from home as in the demos, not with the blocker in the hand. The expert
                # itself needs more than 150 steps for 21 % of its removals.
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
            elif self._async is not None:  # the next chunk asked for while these execute
                chunk = self._async.actions(
                    self._steps, lambda: self._policy_request(tracker, view_index, task), res
                )
            else:
                chunk = self._predict(tracker, view_index, task)
                res.chunks += 1
            for action in islice(chunk, self.horizon_exec):
                fb = self._apply(action, res, record=final)
                if fb.done:
                    res.outcome = "ended"
                    raise EpisodeOver
                obs = self._robot.observe()
                if removal is not None and removal.update(obs):
                    res.outcome = "done"
                    self._place_aside(res)
                    return
                slipped = slip.update(obs["tactile"])
                collided = hit.update(obs, self._last_action)
                if cfg.hold_lift_m > 0:
                    if slipped or collided or slip.fingers == 0:
                        dropped = held is not None and not (slipped or collided)
                        held = hold_z = None
                        if dropped:
                            break  # back to the policy
                    elif held is None:
                        z = self._shelf.site_height(obs["proprio"])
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
                    self._recover("backoff", i, task, res, hit.trigger())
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

    def _relocate(self, i: int, task: Any, res: SubTaskResult, kind: str = "relocate") -> Any:
        """Plan again on the current frames and track the target from the new plan's box for
        it (its grasp sub-task: a VLM may name it differently each time). Returns the sub-task
        with that view and box, or ``task`` unchanged (its tracker too) when the new plan has
        no target box or its box segments nothing. ``kind`` names the recovery recorded:
        "relocate" (the mask was lost) or "reobserve" (``reobserve_target``)."""
        plan, planner_s, _ = self._plan(self._instruction, self._robot.observe())
        self._replan_s += planner_s
        found = next((t for t in getattr(plan, "subtasks", ()) if t.kind == "grasp"), None)
        tracker = (
            None if found is None else self._start_tracker(found, HEAD_VIEWS.index(found.view))
        )
        trigger = {"found": float(tracker is not None), "planner_s": planner_s}
        self._recoveries.append(Recovery(kind, i, task.object, self._steps, trigger))
        if tracker is None:
            return task
        self._trackers[i] = tracker
        res.view = found.view
        return dataclasses.replace(task, view=found.view, box=found.box)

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
        obs = self._robot.observe()
        sat = obs.get("tactile_saturated")  # the sensor's own saturation flags
        n_sat = int(np.sum(sat)) if sat is not None else 0
        res.tactile_saturated_steps += int(n_sat > 0)
        if record:
            self._trace.append([round(float(x), 5) for x in np.asarray(obs["tactile"]).reshape(-1)])
            self._sat.append(n_sat)
        if self._on_step is not None:
            self._on_step(obs, fb)
        return fb
