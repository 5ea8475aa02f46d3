"""Diagnostic probe: run ``spacedex.expert.SideGrasp`` over scene seeds and count what happens.

    python tools/probe_side_grasp.py FIRST LAST ['{"palm_gap": 0.006}'] ['{"layer": 2}'] [--first]

The third argument overrides ``SideGraspConfig`` fields; the fourth holds env reset options
(layer, category, split, ...). ``--first`` grasps the scene's first sub-task (a blocker when the
target is blocked), as a collected demonstration does. Prints one line per seed and a JSON summary by category and
layer. Each line also gives the hand's least clearance over the lip and under the ceiling at the
shelf's front while it glides, transits and enters (``side_grasp.front_gaps``, in mm).
docs/expert.md reports what it found.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import sys
import time

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.expert.side_grasp import SideGrasp, SideGraspConfig, front_gaps
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv


def main(argv: list[str]) -> None:
    subtask = "--first" in argv
    argv = [a for a in argv if a != "--first"]
    first, last = int(argv[0]), int(argv[1])
    overrides = json.loads(argv[2]) if len(argv) > 2 else {}
    options = json.loads(argv[3]) if len(argv) > 3 else {}
    cfg = dataclasses.replace(SideGraspConfig(), **overrides)
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False), subtask_success=True)
    tally: dict[str, list[int]] = collections.defaultdict(lambda: [0, 0])
    failures: collections.Counter[str] = collections.Counter()
    for seed in range(first, last):
        obs, info = env.reset(seed=seed, options=options)
        blockers = [b[1] for b in info.get("blockers", [])]
        if subtask:
            env.set_goal(env.world.scene.subtasks[0])
        policy = SideGrasp(cfg)
        policy.reset(env)
        t0 = time.perf_counter()
        floor_gap = ceiling_gap = float("inf")
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            if policy.phase in ("glide", "transit", "enter"):
                low, high = front_gaps(env)
                floor_gap, ceiling_gap = min(floor_gap, low), min(ceiling_gap, high)
            if terminated or truncated:
                break
        ok = bool(info["is_success"])
        goal = env.world.scene.objects[env.goal_index]
        for key in (f"category:{goal.category}", f"layer:{goal.layer}", "all"):
            tally[key][0] += ok
            tally[key][1] += 1
        if not ok:
            failures[f"{info['failure']} during {policy.phase}"] += 1
        print(
            f"seed {seed} {goal.category:<10} layer {goal.layer} {goal.name!r}: "
            f"{'success' if ok else info['failure']} (phase {policy.phase}, {info['steps']} steps, "
            f"{policy.family}, {policy.transit}, blockers {blockers}, front gaps "
            f"{1000 * floor_gap:.0f} / {1000 * ceiling_gap:.0f} mm, {time.perf_counter() - t0:.1f} s)",
            flush=True,
        )
    env.close()
    summary = {k: f"{s}/{n}" for k, (s, n) in sorted(tally.items())}
    print(json.dumps({"success": summary, "failures": dict(failures)}, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
