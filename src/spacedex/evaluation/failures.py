"""Failure classes of a trial (paper Sec. IV-D), from the simulator's outcome and the agent's log.

``classify`` applies the rules in this order; the first that matches names the failure:

1. success -> no failure;
2. ``planner_no_view``: the planner returned no plan: no head view saw the target with
   confidence above the threshold (TargetNotVisible), or it reported a blocker no view could
   locate (PlannerError);
3. the simulator's terminal failure, mapped one to one: ``shelf_collision`` (robot-shelf contact
   force above ``SimConfig.collision_force_n``: arm-shelf collision), ``deformable_crushed``
   (the target's, a blocker's or the goal's deformation above ``crush_threshold``),
   ``slip_or_drop`` (the target was lifted and then lost, at the step limit), ``knocked_off``
   (another object fell off its board), ``wrong_object`` (an object that is neither the target
   nor one of its blockers was lifted and held as success requires), ``instability`` (the
   physics diverged);
4. ``mask_lost``: a sub-task's box no longer covered its object, so no mask track could start;
5. the step budget ran out (``timeout`` from the simulator) and the target's grasp sub-task ran:
   ``tactile_saturation`` if the target was never lifted to ``success_lift_m`` and some fingertip
   saturated during the grasp (the sensor could not resolve the contact force);
   ``no_grasp`` if the target was never lifted to ``success_lift_m``, or the controller could
   not start the grasp at all (``reset`` raised, e.g. the scripted expert found no reachable
   grasp);
6. ``timeout``: anything else that ran out of steps (the target was lifted but not held for
   ``success_hold_s``, or the blockers' removal used the whole budget).

``planner_no_view`` is the planner's verdict on what the model answered. A back-end that never
answered (no server, HTTP 5xx, every view timed out: BackendUnavailable) is not: it stops the
evaluation, or (``--on-backend-error record``) the trial gets the outcome ``error``.

``error`` (``ERROR``) is not a failure class and never returned by ``classify``: the runner
gives it to a trial that raised (its traceback goes to ``errors.log``), of kind
``backend_unavailable`` or ``exception``. It is neither a success nor a failure of the method:
reports leave it out of every rate and list it apart; a rerun retries it.
"""

from __future__ import annotations

from typing import Any

from spacedex.errors import InputError

FAILURE_CLASSES: dict[str, tuple[str, str]] = {
    "shelf_collision": (
        "arm-shelf collision",
        "robot-shelf contact force above SimConfig.collision_force_n",
    ),
    "slip_or_drop": ("slip or drop", "the target was lifted, then lost before the hold completed"),
    "deformable_crushed": (
        "deformable crushed",
        "the target's, a blocker's or the goal's deformation exceeded crush_threshold",
    ),
    "tactile_saturation": (
        "tactile saturation",
        "out of steps, target never lifted, a fingertip saturated during the grasp",
    ),
    "no_grasp": (
        "no grasp",
        "target never lifted to success_lift_m, or the controller could not start its grasp",
    ),
    "timeout": (
        "timeout",
        "out of steps otherwise (lifted but not held long enough, or stuck removing blockers)",
    ),
    "planner_no_view": (
        "planner found no view",
        "no view above the confidence threshold, or an unlocatable blocker",
    ),
    "mask_lost": ("mask lost", "the plan's box no longer covered its object; no mask track"),
    "knocked_off": ("neighbour knocked off", "another object fell off its board"),
    "wrong_object": (
        "wrong object",
        "an object neither the target nor its blocker was lifted and held for success_hold_s",
    ),
    "instability": ("simulation instability", "the physics diverged (state rolled back)"),
}

# The outcome of a trial that raised (not a failure class: in no rate, counted apart).
ERROR = "error"
ERROR_KINDS = {
    "backend_unavailable": "the planner's back-end was down or unreachable",
    "exception": "the trial raised an exception",
}

_ENV_TERMINAL = (
    "shelf_collision",
    "deformable_crushed",
    "slip_or_drop",
    "knocked_off",
    "wrong_object",
    "instability",
)


def classify(result: dict[str, Any], success_lift_m: float) -> str | None:
    """Failure class of one trial from ``AgentResult.to_dict()``; None for a success."""
    if result.get("success"):
        return None
    plan_type = (result.get("plan") or {}).get("type")
    if plan_type in ("target_not_visible", "error") or result.get("error"):
        return "planner_no_view"
    failure = result.get("robot_failure")
    if failure in _ENV_TERMINAL:
        return failure
    subtasks = result.get("subtasks") or []
    if any(s.get("outcome") == "mask_lost" for s in subtasks):
        return "mask_lost"
    if failure not in (None, "timeout"):
        raise InputError(
            f"unknown simulator failure {failure!r}; expected one of {[*_ENV_TERMINAL, 'timeout']}"
        )
    grasp = next((s for s in subtasks if s.get("kind") == "grasp"), None)
    if grasp is not None and grasp.get("outcome") == "policy_error":
        return "no_grasp"
    ran = grasp is not None and grasp.get("steps", 0) > 0
    if ran and grasp.get("max_lift", 0.0) < success_lift_m:
        return "tactile_saturation" if grasp.get("tactile_saturated_steps", 0) > 0 else "no_grasp"
    return "timeout"
