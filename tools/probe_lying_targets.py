"""Diagnostic probe: the expert's grasp of targets that real removals toppled, planned as they
lie (``side_grasp.lying_half_extents``) and as if upright (the plan before 2026-12-20).

    python tools/probe_lying_targets.py FIRST LAST [OUT.jsonl] ['{"blocker_along": 0.01}']

For each blocked train scene seed in [FIRST, LAST): the expert removes the blockers for real
(``collect.remove_for_real``, as ``spacedex collect --removed-fraction 1`` does); when that left
the target tilted past ``TIPPED_DEG``, the target's grasp runs twice from the same snapshot,
once per plan. Prints one line per toppled target and a JSON summary; OUT.jsonl (appended,
read back on a rerun, which skips the seeds it holds) keeps one record per blocked seed. The
expert uses ``--entry-rise 0.03`` and the overrides (default: the ba240 recipe's).
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from unittest import mock

import numpy as np

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.expert import side_grasp
from spacedex.expert.collect import make_expert, remove_for_real, roll_expert, start_first_subtask
from spacedex.io import append_jsonl, read_jsonl
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv

ENTRY_RISE = 0.03


def probe_seed(env, seed: int, overrides: dict) -> dict | None:
    """The seed's record; None when its target is not blocked."""
    start_first_subtask(env, seed, "train")
    u = env.unwrapped
    if len(u.world.scene.subtasks) < 2:
        return None
    target = u.world.scene.objects[0]
    rec = {"seed": seed, "object": target.name, "category": target.category}
    _steps, failure = remove_for_real(
        env, lambda: make_expert(seed, None, ENTRY_RISE, overrides), u.max_steps
    )
    rot = u.data.xmat[u.world.object_body_ids[0]].reshape(3, 3)
    rec.update(
        removal=failure,
        tilt_deg=round(float(np.degrees(np.arccos(np.clip(rot[2, 2], -1.0, 1.0)))), 1),
    )
    if failure is not None or side_grasp.lying_half_extents(target, rot) is None:
        return rec
    snap = u.snapshot()
    for plan in ("as_lying", "as_upright"):
        obs = u.restore(snap)
        upright = mock.patch.object(side_grasp, "lying_half_extents", lambda *a: None)
        with upright if plan == "as_upright" else contextlib.nullcontext():
            expert = make_expert(seed, None, ENTRY_RISE, overrides)
            run = roll_expert(env, expert, obs)
        rec[plan] = {
            "success": bool(run.info["is_success"]),
            "failure": run.info["failure"] if run.error is None else "expert_error",
            "family": getattr(expert, "family", None),
        }
    return rec


def main(argv: list[str]) -> None:
    if len(argv) < 2 or not (argv[0].isdigit() and argv[1].isdigit()):
        sys.exit(f"expected FIRST LAST seeds (integers), got {argv!r}\n{__doc__}")
    first, last = int(argv[0]), int(argv[1])
    out = Path(argv[2]) if len(argv) > 2 else None
    overrides = json.loads(argv[3]) if len(argv) > 3 else {"blocker_along": 0.01}
    done = {r["seed"]: r for r in read_jsonl(out)} if out else {}
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False), subtask_success=True)
    recs = []
    for seed in range(first, last):
        if seed not in done:
            done[seed] = probe_seed(env, seed, overrides) or {"seed": seed, "blocked": False}
            if out is not None:
                append_jsonl(out, done[seed])
        rec = done[seed]
        recs.append(rec)
        if "as_lying" in rec:
            print(
                seed, rec["object"], rec["tilt_deg"], rec["as_lying"], rec["as_upright"], flush=True
            )
    toppled = [r for r in recs if "as_lying" in r]
    summary = {
        "seeds": [first, last],
        "blocked": sum("removal" in r for r in recs),
        "removed": sum("removal" in r and r["removal"] is None for r in recs),
        "toppled": len(toppled),
        "grasped_as_lying": sum(r["as_lying"]["success"] for r in toppled),
        "grasped_as_upright": sum(r["as_upright"]["success"] for r in toppled),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main(sys.argv[1:])
