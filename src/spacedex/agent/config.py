"""The agent's settings (``AgentConfig``) and the names other layers share with it."""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

from spacedex.agent.oracles import DEFAULT_ORACLES, ORACLES
from spacedex.config import Config, check, check_choice, check_range
from spacedex.perception.masks import CONTROLLER_MASKS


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
    # Both on by default since 2026-12-25, chosen on val-100 (with the lines of the carry and
    # of the way home starting where the last motion ended): the scripted expert 55 -> 71
    # (blocked 21 -> 37 of 60, 17 / 1 discordant), the shipped controller 32 -> 36
    # (docs/evaluation.md). Without the turn the IK is asked for home's orientation from the
    # line's first point and can turn the wrist by 5 rad in one step; without the posture the
    # arm reaches home's site on another elbow branch, and the joint blend home from there
    # swings the hand through the space in front of the boards.
    # The hand turns from its held orientation to home's along the line home.
    aside_turn_home: bool = True
    # Along the line home (place-aside and retreat) the IK's null space is pulled toward
    # home's joints, so the arm arrives on home's elbow branch and the blend home is short.
    line_home_posture: bool = True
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
    # After a removal, plan once more on the current frames before the target's grasp and
    # track the target from the new plan's box: the removal may have moved the target, and the
    # mask tracked through it (hand in view) drifts or is lost, and the goal vector is measured
    # from that mask. Off, the target keeps the mask tracked since the planning frame.
    reobserve_target: bool = False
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
    # The simulator's truth the agent may use, by name (spacedex.agent.oracles.ORACLES);
    # every record and report names them. () is what a real robot gives.
    oracles: tuple[str, ...] = DEFAULT_ORACLES
    # The shelf the guard and the place-aside plan against when oracle "shelf" is off:
    # "estimated", measured from the head cameras' sensed depth at the episode's start
    # (perception.shelf_estimate; chosen on val-100: 32/100 against 27 with "nominal", shelf
    # collisions 21 -> 9), a description a user measures once (a JSON file), or "nominal", the
    # envelope of the train shelves (for a robot without head depth).
    shelf_description: str = "estimated"
    # Removal done (RemovalDetector, without oracle "removal"): a hold (at least
    # removal_min_fingers fingertips over contact_force_n, or the hand's summed |effort| at
    # least removal_grip_effort_nm; 0 = fingertips only) with the grasp site risen
    # removal_lift_m since it began, for removal_hold_steps steps. Chosen on train-split
    # removals of the scripted expert against the simulator's held event (tools/
    # calibrate_detectors.py: 27 of 27 detected, none falsely, median 2 steps early).
    removal_lift_m: float = 0.03
    removal_hold_steps: int = 20
    removal_min_fingers: int = 1
    removal_grip_effort_nm: float = 1.5
    removal_gap_steps: int = 0
    # Back-off (EffortCollisionDetector, without oracle "contact"): the push at the hand (N)
    # that the arm's efforts show beyond what the commanded motion needs, for this many steps;
    # backoff_touch_push_n while a fingertip touches (a held object weighs on the arm). 20/30 N
    # on train rollouts: precision 0.78, recall 0.62 of contacts over 10 N, false alarms in 2
    # of 32 contact-free runs; 12 N caught 0.95 but falsely in 5 of 32, and a false back-off
    # under the scripted expert lost a trial.
    backoff_push_n: float = 20.0
    backoff_touch_push_n: float = 30.0
    backoff_push_steps: int = 1
    # What the controller is shown of the tracked mask (perception.masks.CONTROLLER_MASKS): the
    # mask ablations. Only the controller's input changes; the goal vector and the agent's
    # signals still use the tracked mask.
    controller_mask: str = "tracked"
    controller_mask_noise_px: int = 2
    # Asynchronous inference (spacedex.agent.async_chunks, docs/speed.md): the next chunk is
    # requested async_latency_steps control steps before the executed part of the current one
    # runs out, from that step's observation, and computed while those steps execute (in a
    # background thread with async_thread); where the two chunks plan the same steps they are
    # blended: "weighted" (async_blend_weight on the new chunk, as LeRobot's async client),
    # "linear" (a ramp from the old chunk to the new) or "latest". Off: as synchronous.
    async_inference: bool = False
    async_latency_steps: int = 2  # 20 Hz control: 100 ms; a cpu-preset chunk takes about 30
    async_blend: str = "weighted"
    async_blend_weight: float = 0.7
    async_thread: bool = True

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
        check_range("removal_lift_m", self.removal_lift_m, 1e-3, 0.3)
        check_range("removal_hold_steps", self.removal_hold_steps, 1)
        check_range("removal_grip_effort_nm", self.removal_grip_effort_nm, 0.0)
        check_range("removal_gap_steps", self.removal_gap_steps, 0)
        check_range("removal_min_fingers", self.removal_min_fingers, 1, 5)
        check_range("backoff_touch_push_n", self.backoff_touch_push_n, 1e-3)
        check_range("backoff_push_n", self.backoff_push_n, 1e-3)
        check_range("backoff_push_steps", self.backoff_push_steps, 1)
        check_choice("controller_mask", self.controller_mask, CONTROLLER_MASKS)
        check_range("controller_mask_noise_px", self.controller_mask_noise_px, 0, 32)
        check_range("async_latency_steps", self.async_latency_steps, 0)
        check_choice("async_blend", self.async_blend, ("weighted", "linear", "latest"))
        check_range("async_blend_weight", self.async_blend_weight, 0.0, 1.0)
        unknown = sorted(set(self.oracles) - set(ORACLES))
        check(not unknown, f"oracles: unknown {unknown}; expected some of {list(ORACLES)}")
        check(
            bool(self.shelf_description),
            "shelf_description must be 'nominal', 'estimated' or a JSON file",
        )


# Removal outcomes after which the blocker is out of the way (placed aside).
REMOVED = ("done", "done_at_limit", "done_on_hold")
PLACE_ASIDE_MARK = "place_aside"  # the robot's pose mark at the first place-aside


def takes_seed(policy: Any) -> bool:
    """Whether ``policy.predict_chunk`` accepts ``seed=`` (a diffusion policy's initial noise);
    scripted and state policies are deterministic and do not."""
    return "seed" in inspect.signature(policy.predict_chunk).parameters


def with_policy_oracle(cfg: AgentConfig, privileged: bool) -> AgentConfig:
    """A privileged controller (the scripted expert, the state policy) reads the scene, so it
    brings oracle ``policy`` with it, named in every record as any other oracle."""
    if privileged and "policy" not in cfg.oracles:
        return cfg.override(oracles=[*cfg.oracles, "policy"])
    return cfg
