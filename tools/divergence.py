"""Diagnostic: where a checkpoint's closed-loop path leaves the expert's on the same scene.

    python tools/divergence.py CHECKPOINT --seeds 20000:20006 [--split train] [--resolution 128]

Per scene seed it runs the scripted expert from the reset and records its grasp-site path and
phases, then the policy from the same reset (``spacedex.expert.dagger.rollout``: ground-truth
goal mask, the demos' view rule) and replays its snapshots for its path. It prints one JSON
line per seed: the expert's phase start steps, the first step at which the policy's grasp site
is 2 / 5 cm from the expert's at the same step, the distance at each phase start, the largest
arm-joint gap at the policy's last step, both outcomes; then one summary line of medians.
Time-aligned: a policy that follows the path but lags shows up too, as it would against the
shelf. CHECKPOINT is anything ``spacedex eval --policy`` loads, the state reference included.
docs/reproduce.md ("Eighth run") and docs/policy.md ("Action frame: the grasp site") report it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.evaluation.policies import load_eval_policy
from spacedex.expert import dagger
from spacedex.expert.collect import _env, _parse_seeds, start_first_subtask
from spacedex.expert.side_grasp import SideGrasp
from spacedex.sim.robot import N_ARM


def expert_path(env, seed: int, split: str, max_steps: int):
    obs = start_first_subtask(env, seed, split)
    u = env.unwrapped
    expert, site = SideGrasp(), u.world.robot.grasp_site
    expert.reset(env)
    path, joints, phases, info = [], [], {}, {"failure": "timeout"}
    for t in range(max_steps):
        action = expert.act(obs)
        phases.setdefault(expert.phase, t)
        path.append(u.data.site_xpos[site].copy())
        joints.append(np.asarray(obs["proprio"][:N_ARM], float))
        obs, _r, term, trunc, info = env.step(action)
        if term or trunc:
            break
    return np.array(path), np.array(joints), phases, info["failure"]


def policy_path(env, policy, seed: int, split: str, max_steps: int):
    record, snaps = dagger.rollout(env, policy, seed, split, max_steps)
    u, site = env.unwrapped, env.unwrapped.world.robot.grasp_site
    path, joints = [], []
    for snap in snaps:
        obs = u.restore(snap)
        path.append(u.data.site_xpos[site].copy())
        joints.append(np.asarray(obs["proprio"][:N_ARM], float))
    return np.array(path), np.array(joints), record["policy_failure"]


def first_above(gap: np.ndarray, threshold: float) -> int | None:
    return int(np.argmax(gap > threshold)) if (gap > threshold).any() else None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--seeds", default="20000:20006")
    p.add_argument("--split", default="train")
    p.add_argument("--resolution", type=int, default=128)
    p.add_argument("--max-steps", type=int, default=300)
    a = p.parse_args()
    torch.set_num_threads(1)
    start, stop = _parse_seeds(a.seeds)
    policy = load_eval_policy(a.checkpoint)
    env = _env(a.resolution, a.max_steps)
    rows = []
    for seed in range(start, stop):
        e_path, e_q, phases, e_fail = expert_path(env, seed, a.split, a.max_steps)
        p_path, p_q, p_fail = policy_path(env, policy, seed, a.split, a.max_steps)
        n = min(len(e_path), len(p_path))
        gap = np.linalg.norm(e_path[:n] - p_path[:n], axis=1)

        row = {
            "seed": seed,
            "expert_failure": e_fail,
            "expert_steps": len(e_path),
            "phases": phases,
            "policy_failure": p_fail,
            "policy_steps": len(p_path),
            "first_2cm": first_above(gap, 0.02),
            "first_5cm": first_above(gap, 0.05),
            "gap_at_phase_m": {k: round(float(gap[min(v, n - 1)]), 3) for k, v in phases.items()},
            "joint_gap_at_end_rad": round(float(np.abs(e_q[n - 1] - p_q[n - 1]).max()), 3),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)

    def median(key: str) -> float | None:
        vals = [r[key] for r in rows if r[key] is not None]
        return float(np.median(vals)) if vals else None

    print(json.dumps({"summary": {
        "seeds": len(rows),
        "median_first_2cm": median("first_2cm"),
        "median_first_5cm": median("first_5cm"),
        "median_transit_start": float(np.median([r["phases"].get("transit", 0) for r in rows])),
        "median_gap_at_transit_m": float(np.median(
            [r["gap_at_phase_m"].get("transit", np.nan) for r in rows])),
        "median_policy_steps": median("policy_steps"),
    }}))  # fmt: skip


if __name__ == "__main__":
    main()
