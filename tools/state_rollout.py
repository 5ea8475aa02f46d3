"""Diagnostic: a StatePolicy run closed loop on the demonstrations' own kind of episode.

    python tools/state_rollout.py POLICY_DIR A:B [--split train] [--exec 16] [--out FILE.json]

For each scene seed in A..B-1 it runs ``spacedex.expert.dagger.rollout``: a reset as
``spacedex collect`` does (the scene's first sub-task as the goal: the target, or a blocker
when the target is blocked), then the policy's chunks with ``--exec`` actions each until the
episode ends. It prints one line per seed and a JSON summary. No planner, no recovery: what is
measured is the cloned controller alone. Seeds that a dataset was collected on are its own
scenes; others are new scenes of the same split. docs/policy.md ("A privileged state
reference") reports it.
"""

from __future__ import annotations

import argparse
import collections
import json

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.expert.dagger import rollout
from spacedex.io import atomic_write_json
from spacedex.policy.state import StatePolicy
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy")
    p.add_argument("seeds", help="A:B")
    p.add_argument("--split", default="train")
    p.add_argument("--exec", type=int, default=None, help="actions run per chunk (the policy's)")
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--out", help="also write the summary here")
    a = p.parse_args()
    policy = StatePolicy.from_pretrained(a.policy)
    if a.exec is not None:
        policy.cfg = policy.cfg.override(n_action_steps=a.exec)
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=a.max_steps))
    lo, hi = (int(x) for x in a.seeds.split(":"))
    rows = []
    for seed in range(lo, hi):
        record, _snaps = rollout(env, policy, seed, a.split, a.max_steps)
        rows.append({"seed": seed, "success": record["policy_success"],
                     "failure": record["policy_failure"], "steps": record["policy_steps"]})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    summary = {
        "policy": a.policy,
        "seeds": a.seeds,
        "split": a.split,
        "exec": policy.cfg.n_action_steps,
        "successes": sum(r["success"] for r in rows),
        "episodes": len(rows),
        "failures": dict(collections.Counter(r["failure"] for r in rows if not r["success"])),
    }
    print(json.dumps(summary))
    if a.out:
        atomic_write_json(a.out, {**summary, "episodes_detail": rows})


if __name__ == "__main__":
    main()
