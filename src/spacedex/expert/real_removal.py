"""Demos after a real removal (``spacedex collect --removed-fraction``): the expert removes the
blockers for real, as the agent does, so the target's grasp that follows starts from wherever
those grasps left it, pushed or knocked over at times.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from spacedex.expert.rollout import roll_expert


def remove_for_real(env, make_remover: Callable[[], Any], max_steps: int) -> tuple[int, str | None]:
    """From :func:`start_first_subtask` on a blocked scene, as the agent removes blockers: a
    fresh ``make_remover()`` grasps each blocker in turn (at most ``max_steps`` control steps);
    each held one is taken out of the scene where the agent releases it and the robot is put
    home. The target is then the goal, standing wherever those grasps left it. Returns the
    removals' control steps and None, or the steps so far and why a removal failed."""
    from spacedex.agent import AgentConfig
    from spacedex.scripted_paths import release_point

    u = env.unwrapped
    subtasks = u.world.scene.subtasks
    release, steps = AgentConfig().aside_release, 0
    for body, after in zip(subtasks[:-1], subtasks[1:], strict=True):
        if u.world.object_bodies[u.goal_index] != body:
            u.set_goal(body)
        run = roll_expert(env, make_remover(), u.observe(), max_steps=max_steps, record=False)
        steps += run.steps
        if run.error is not None:
            return steps, "removal_expert_error"
        if not run.info["is_success"]:
            return steps, f"removal_{run.info['failure']}"
        held = u.data.xipos[u.world.object_body_ids[u.world.object_bodies.index(body)]].copy()
        u.set_goal(after)
        u.put_aside(body, release_point(release, held))
        u.put_robot_home()
    return steps, None


def _target_change(env, start: tuple[np.ndarray, np.ndarray]) -> tuple[float, float]:
    """How far (m) the target moved since ``start`` (its position and rotation) and how far
    (degrees) its up axis tipped."""
    u = env.unwrapped
    body = u.world.object_body_ids[0]
    pos, rot = u.data.xipos[body], u.data.ximat[body].reshape(3, 3)
    cos = float(np.clip(start[1][:, 2] @ rot[:, 2], -1.0, 1.0))
    return float(np.linalg.norm(pos - start[0])), float(np.degrees(np.arccos(cos)))
