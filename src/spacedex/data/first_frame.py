"""A demonstration's first frame, made from its scene seed: where collection starts an episode
and where ``data.goals`` rebuilds it (datasets store no object poses).

One demonstration is one grasp: the scene's first sub-task by ground truth, a blocker when the
target is blocked, as the agent runs the controller once per sub-task. A ``cleared`` demo
starts a blocked scene where the agent leaves it after the last removal: every blocker dropped
where the agent releases it, the arm at home and the target the goal.

It lives in the data layer, below the expert and the agent, so that rebuilding a dataset's
frames needs neither; ``spacedex.expert.collect`` re-exports :func:`start_first_subtask`.
"""

from __future__ import annotations

import numpy as np

# Where cleared demos drop each blocker: the agent's default ``AgentConfig.aside_release``
# (x, y, z), mirrored to the held object's side as ``scripted_paths.release_point`` does. A
# copy, since data sits below the agent; tests/expert/test_collect.py pins it to the agent's,
# and a change there must be made here too, or old cleared demos no longer rebuild.
ASIDE_RELEASE = (0.2, -0.45, 0.55)


def aside_point(held: np.ndarray) -> np.ndarray:
    """Where a blocker held at ``held`` is dropped: ``ASIDE_RELEASE`` on its side of the shelf."""
    point = np.asarray(ASIDE_RELEASE, float).copy()
    point[1] = abs(point[1]) * (1.0 if held[1] > 0 else -1.0)
    return point


def start_first_subtask(env, seed: int, split: str, cleared: bool = False) -> dict:
    """Reset to scene ``seed`` with its first sub-task as the goal; the observation. With
    ``cleared``, the blockers are put aside first and the target is the goal (it is not nudged
    as a real removal may nudge it)."""
    env.reset(seed=seed, options={"split": split})
    u = env.unwrapped
    subtasks = u.world.scene.subtasks
    if not cleared:
        u.set_goal(subtasks[0])
        return u.observe()
    for body in subtasks[:-1]:
        held = u.data.xipos[u.world.object_body_ids[u.world.object_bodies.index(body)]]
        u.put_aside(body, aside_point(held))
    return u.observe()
