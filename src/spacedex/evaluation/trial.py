"""One evaluation trial: reset the simulator to a TrialSpec's scene, run the agent, make a record.

The record is one JSON-ready dict (one line of ``trials.jsonl``): the scene (seed, object,
category, layer, shelf variant, blockers, per-view target visibility), what the agent did
(chosen view, sub-tasks, recoveries), the outcome (success, failure class, the simulator's own
failure), effort (steps, simulated and wall time, planner and policy time) and the reduced
tactile trace of the target's grasp (for the force-intensity figure).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from spacedex.agent import PLACE_ASIDE_MARK, SpaceDexAgent
from spacedex.evaluation.failures import classify
from spacedex.evaluation.observe import watching
from spacedex.evaluation.plan_score import score_plan
from spacedex.evaluation.seeds import TrialSpec
from spacedex.evaluation.sim_robot import SimRobot
from spacedex.evaluation.video import TrialVideo
from spacedex.perception.redact import MAX_REASON_CHARS, safe

RECORD_VERSION = 1
# Fields that time the machine, not the trial: two runs of one trial differ only here.
WALL_CLOCK_FIELDS = ("wall_time_s", "planner_s", "policy_s")


def without_wall_clock(record: dict[str, Any]) -> dict[str, Any]:
    """The record without its wall-clock fields (a relocation's trigger times its replan)."""
    out = {k: v for k, v in record.items() if k not in WALL_CLOCK_FIELDS}
    out["recoveries"] = [
        {**r, "trigger": {k: v for k, v in r["trigger"].items() if k != "planner_s"}}
        for r in record.get("recoveries", [])
    ]
    return out


def run_trial(
    spec: TrialSpec,
    env: Any,
    agent: SpaceDexAgent,
    method: str,
    video_path: str | Path | None = None,
    rerun_path: str | Path | None = None,
) -> dict[str, Any]:
    """Run the agent on ``spec``'s scene through ``SimRobot``, lending it only the oracles its
    config names, and judge the trial from the simulator's truth (``SimJudge``). With
    ``video_path`` or ``rerun_path`` the trial is watched (``evaluation.observe``) and filmed
    or recorded for rerun; its record is the same either way."""
    t0 = time.perf_counter()
    robot = SimRobot(env)
    obs, info = robot.reset(seed=spec.scene_seed, options=spec.reset_options())
    u = env.unwrapped
    scene = u.world.scene
    truth = robot.judge.scene_truth()  # the planning frame's truth, for the plan score
    enabled = tuple(agent.cfg.oracles)
    film = TrialVideo(u.cfg.control_hz) if video_path is not None else None
    recording = _recording(rerun_path, spec, method, u.cfg.control_hz)
    observers = [o for o in (film, recording) if o is not None]
    try:
        with watching(agent, robot, observers) as watched:
            result = agent.run(
                watched, obs["instruction"], seed=spec.scene_seed, oracles=robot.oracles(enabled)
            )
    except BaseException:
        if recording is not None:
            recording.abandon()
        raise
    r = result.to_dict()
    judge = robot.judge
    final = judge.info
    # The truth of each sub-task's steps, beside what the agent did in them.
    for sub in r["subtasks"]:
        sub.update(judge.span(sub["first_step"], sub["steps"]))
    r["success"] = bool(final.get("is_success", False))
    r["robot_failure"] = final.get("failure")
    failure = classify(r, u.cfg.success_lift_m)
    outcome = "success" if r["success"] else f"failure ({failure})"
    if recording is not None:
        recording.describe(f"{method}, trial {spec.index} ({spec.trial_id}): {r['instruction']}; {outcome}")  # fmt: skip
        recording.close()
    video = None
    if film is not None and film.n_frames:
        title = (
            f"{method}, trial {spec.index} ({spec.trial_id}): {outcome}\n{r['instruction']}"
            "   (left, front, right: the controller's mask red; wrist)"
        )
        video = str(film.write(video_path, title))
    # What the removals did to the target before its grasp began (blocked trials only), and
    # what the blocker's grasp alone had done, when the first place-aside began.
    target_mark = f"subtask_{len(r['subtasks']) - 1}"
    moved = judge.moved_at_mark(0, target_mark) if scene.blockers and r["subtasks"] else None
    grasped = judge.moved_at_mark(0, PLACE_ASIDE_MARK) if moved else None
    grasp = next((x for x in r["subtasks"] if x["kind"] == "grasp"), None)
    first = grasp["first_step"] if grasp else len(judge.steps)
    lift_trace = [round(x["target_lift"], 5) for x in judge.steps[first:]] if grasp else []
    plan = r["plan"]
    return {
        "version": RECORD_VERSION,
        "method": method,
        **spec.to_dict(),
        "object": scene.objects[0].name,
        "object_key": scene.target,
        "instruction": r["instruction"],
        "oracles": list(enabled),
        "occluded": bool(scene.blockers),
        "blockers": [list(b) for b in scene.blockers],
        "blockers_cleared": final.get("blockers_cleared"),
        "target_visibility": info.get("target_visibility"),
        "plan_type": plan.get("type"),
        "chosen_view": r["chosen_view"],
        "plan_confidence": plan.get("confidence"),
        "plan_reason": plan.get("reason") or plan.get("error"),
        "plan_score": score_plan(plan, truth, scene.objects[0].name, _threshold(agent)).to_dict(),
        "subtasks": r["subtasks"],
        "success": r["success"],
        "failure": failure,
        "env_failure": r["robot_failure"],
        "recoveries": r["recoveries"],
        # A re-observation of the target is a planned step, not a recovery from a fault.
        "n_recoveries": sum(x["kind"] != "reobserve" for x in r["recoveries"]),
        "steps": int(r["steps"]),
        "sim_time_s": float(final.get("time", 0.0)),
        "wall_time_s": time.perf_counter() - t0,
        "planner_s": r["planner_s"],
        "policy_s": r["policy_s"],
        "max_shelf_force": max((x["shelf_force"] for x in judge.steps), default=0.0),
        # [robot body, shelf part] of the contact that ended a shelf_collision trial.
        "collision_contact": final.get("shelf_contact")
        if r["robot_failure"] == "shelf_collision"
        else None,
        "goal_touched": bool(grasp and grasp["touched"]),
        "target_moved_m": None if moved is None else round(moved[0], 4),
        "target_tipped_deg": None if moved is None else round(moved[1], 1),
        "target_moved_at_aside_m": None if grasped is None else round(grasped[0], 4),
        "target_tipped_at_aside_deg": None if grasped is None else round(grasped[1], 1),
        "guarded_steps": int(r.get("guarded_steps", 0)),
        "shelf_estimate": r.get("shelf_estimate"),  # what the agent measured of the shelf
        "control_hz": float(u.cfg.control_hz),
        "tactile_trace": r["tactile_trace"],
        "saturated_trace": r["saturated_trace"],
        "lift_trace": lift_trace,
        "video": video,
    }


def _recording(path: str | Path | None, spec: TrialSpec, method: str, hz: float) -> Any:
    if path is None:
        return None
    from spacedex.evaluation.rerun_log import RerunRecording
    from spacedex.sim.robot import JOINTS

    return RerunRecording(path, f"{method} {spec.trial_id}", hz, list(JOINTS))


def _threshold(agent: SpaceDexAgent) -> float:
    """The planner's view-confidence threshold (the truth's best view must pass it too)."""
    return float(getattr(getattr(agent.planner, "cfg", None), "confidence_threshold", 0.5))


def _short_traceback(tb: str, head: int = 4000, tail: int = 12000) -> str:
    # The head says where it began, the tail what raised; scrubbed, since a client's error
    # can quote a server's reply (and the reply an echoed API key).
    if len(tb) > head + tail:
        tb = f"{tb[:head]}\n... [{len(tb) - head - tail} characters cut] ...\n{tb[-tail:]}"
    return safe(tb, head + tail + 200) or ""


def error_record(
    spec: TrialSpec,
    method: str,
    exc: BaseException,
    tb: str,
    wall_time_s: float,
    kind: str = "exception",
) -> dict[str, Any]:
    """The record of a trial that raised: outcome ``error``, with the (scrubbed) traceback.

    It has every field a normal record has (unknown ones empty). An ``error`` trial is neither
    a success nor a failure of the method: summaries leave it out of every rate and count it
    apart, paired comparisons leave it out of the pairs, and a rerun retries it. ``kind`` is
    ``backend_unavailable`` when the planner's back-end was down, else ``exception``.
    """
    return {
        "version": RECORD_VERSION,
        "method": method,
        **spec.to_dict(),
        "object": None,
        "object_key": None,
        "instruction": None,
        "oracles": None,
        "occluded": None,  # unknown: counted in neither occlusion row
        "blockers": [],
        "blockers_cleared": None,
        "target_visibility": None,
        "plan_type": None,
        "chosen_view": None,
        "plan_confidence": None,
        "plan_reason": None,
        "plan_score": None,
        "subtasks": [],
        "success": False,
        "failure": "error",
        "env_failure": None,
        "recoveries": [],
        "n_recoveries": 0,
        "steps": 0,
        "sim_time_s": 0.0,
        "wall_time_s": float(wall_time_s),
        "planner_s": 0.0,
        "policy_s": 0.0,
        "max_shelf_force": 0.0,
        "goal_touched": False,
        "guarded_steps": 0,
        "control_hz": None,
        "tactile_trace": [],
        "saturated_trace": [],
        "lift_trace": [],
        "video": None,
        "error": safe(f"{type(exc).__name__}: {exc}", MAX_REASON_CHARS),
        "error_kind": kind,
        "traceback": _short_traceback(tb),
    }
