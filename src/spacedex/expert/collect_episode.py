"""One collection attempt: :func:`run_episode` starts a scene (cleared or after a real removal
where the seed draws it), runs the expert on it, perturbed where the seed draws a recovery, and
returns its log record and frames.
"""

from __future__ import annotations

import time
import zlib
from typing import Any

from spacedex.data.first_frame import start_first_subtask
from spacedex.expert.collect_args import expert_config
from spacedex.expert.real_removal import _target_change, remove_for_real
from spacedex.expert.rollout import ArmNoise, roll_expert


def make_expert(
    seed: int,
    perturbation: str | None,
    entry_rise: float = 0.0,
    overrides: dict[str, Any] | None = None,
):
    from spacedex.expert.recovery import RecoveryWrapper
    from spacedex.expert.side_grasp import SideGrasp

    expert = SideGrasp(expert_config(entry_rise, overrides))
    return RecoveryWrapper(expert, perturbation, rng_seed=seed) if perturbation else expert


def choose_cleared(seed: int, fraction: float) -> bool:
    """Deterministic per seed, independent of the recovery draw: about ``fraction`` of seeds."""
    return (zlib.crc32(f"cleared-{seed}".encode()) % 10_000) / 10_000 < fraction


def choose_removed(seed: int, fraction: float) -> bool:
    """As :func:`choose_cleared`, on its own draw (a seed chosen for both starts cleared)."""
    return (zlib.crc32(f"removed-{seed}".encode()) % 10_000) / 10_000 < fraction


def run_episode(
    env,
    seed: int,
    split: str,
    recovery_fraction: float,
    perturbation: str | None = "auto",
    action_noise: float = 0.0,
    cleared_fraction: float = 0.0,
    entry_rise: float = 0.0,
    expert_overrides: dict[str, Any] | None = None,
    removed_fraction: float = 0.0,
) -> tuple[dict, dict | None]:
    """One expert attempt. Returns (log record, frames or None when the expert raised).

    ``perturbation="auto"`` picks it with ``choose_perturbation(seed, recovery_fraction)``; a
    kind or None forces it (tests). A perturbation whose trigger phase is never reached (the
    episode ended first) is recorded as none: it is not a recovery demo. ``action_noise`` > 0
    executes the expert's arm targets plus :class:`ArmNoise` and stores the targets without it.
    ``cleared_fraction`` of the seeds start cleared (:func:`start_first_subtask`) when blocked,
    ``removed_fraction`` of the others after a real removal (:func:`remove_for_real`).
    """
    from spacedex.expert.recovery import choose_perturbation
    from spacedex.sim.robot import N_ARM

    planned = (
        choose_perturbation(seed, recovery_fraction) if perturbation == "auto" else perturbation
    )
    t0 = time.perf_counter()
    cleared = choose_cleared(seed, cleared_fraction)
    obs = start_first_subtask(env, seed, split, cleared)
    u = env.unwrapped
    scene = u.world.scene
    removed = not cleared and len(scene.subtasks) > 1 and choose_removed(seed, removed_fraction)
    extra: dict[str, Any] = {}
    if removed:
        body = u.world.object_body_ids[0]
        start = u.data.xipos[body].copy(), u.data.ximat[body].reshape(3, 3).copy()
        remover = lambda: make_expert(seed, None, entry_rise, expert_overrides)  # noqa: E731
        steps, failure = remove_for_real(env, remover, u.max_steps)
        moved, tipped = _target_change(env, start)
        extra = {"removal_steps": steps, "target_moved_m": round(moved, 5),
                 "target_tipped_deg": round(tipped, 3)}  # fmt: skip
        if failure is None:
            from spacedex.data.goals import first_frame_goals

            obs = u.observe()
            extra["goal_vectors"] = first_frame_goals(env, obs["head_mask"])
    goal = scene.objects[u.goal_index]
    record: dict[str, Any] = {
        "instruction": obs["instruction"],
        "object": goal.name,
        "category": goal.category,
        "layer": int(goal.layer),
        "scene_target": scene.target,
        "subtask": "grasp" if goal.body == scene.objects[0].body else "remove",
        "cleared": cleared and len(scene.subtasks) > 1,
        "removed": removed,
        **extra,
        "shelf_variant": scene.shelf_variant,
        "seed": int(seed),
        "split": split,
        "success": False,
        "perturbation": None,
        "perturbation_step": None,
        "perturbation_planned": planned,
    }
    if removed and "goal_vectors" not in extra:  # a removal failed: no demo of the target
        record.update(failure=failure, steps=steps, phase="removal")
        record["wall_s"] = round(time.perf_counter() - t0, 3)
        return record, None
    expert = make_expert(seed, planned, entry_rise, expert_overrides)
    noise = ArmNoise(action_noise, seed, N_ARM) if action_noise > 0 else None
    run = roll_expert(env, expert, obs, noise=noise)
    if run.error is not None:  # a crash of the script is a failed attempt, logged with its cause
        record.update(failure="expert_error", steps=run.steps, phase=getattr(expert, "phase", None))
        record["error"] = run.error
        record["wall_s"] = round(time.perf_counter() - t0, 3)
        return record, None
    pert = getattr(expert, "perturbation", None)
    if pert is not None and pert.step is not None:
        record.update(perturbation=pert.kind, perturbation_step=int(pert.step))
        record["perturbation_params"] = pert.params
    record.update(
        success=bool(run.info["is_success"]),
        failure=run.info["failure"],
        steps=run.steps,
        phase=expert.phase,
        wall_s=round(time.perf_counter() - t0, 3),
    )
    return record, run.frames
