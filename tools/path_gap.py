"""Diagnostic: how far a StatePolicy's hand and arm stray from the scripted expert's on the same
scenes.

    python tools/path_gap.py POLICY_DIR A:B [--split train] [--out FILE.json]

For each scene seed it runs the expert, then the policy (16 actions a chunk), both from the reset
``spacedex collect`` uses, and prints the grasp site's distance (cm) between the two runs and
the largest arm-joint gap (rad) between their commands at steps 10, 30, 60 and 90 and where the
policy's episode ended, with both outcomes and the expert's phase there. docs/policy.md
("Action frame: the grasp site") quotes it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.expert.collect import start_first_subtask
from spacedex.expert.side_grasp import SideGrasp
from spacedex.io import atomic_write_json
from spacedex.policy.state import StatePolicy
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv
from spacedex.sim.robot import N_ARM

STEPS = (10, 30, 60, 90)


class _Expert:
    """The scripted expert, one command a step; None once its script has run out."""

    def __init__(self) -> None:
        self.script, self.phases = SideGrasp(), []

    def reset(self, env) -> None:
        self.script.reset(env)

    def __call__(self, obs: dict) -> np.ndarray | None:
        action = self.script.act(obs)
        if self.script.phase == "done":
            return None
        self.phases.append(self.script.phase)
        return action


class _Chunks:
    """A policy run as the rollouts run it: a chunk, its first n_action_steps, then the next."""

    def __init__(self, policy: StatePolicy) -> None:
        self.policy, self.queue = policy, []

    def reset(self, env) -> None:
        self.policy.reset(env)
        self.queue = []

    def __call__(self, obs: dict) -> np.ndarray:
        if not self.queue:
            self.queue = list(self.policy.predict_chunk(obs)[: self.policy.cfg.n_action_steps])
        return self.queue.pop(0)


def _run(env, seed: int, split: str, controller, max_steps: int):
    """(grasp-site path (T, 3), commands (T, 22), last info) of one episode."""
    u = env.unwrapped
    obs = start_first_subtask(env, seed, split)
    controller.reset(env)
    site, commands, info = [], [], {}
    while len(site) < max_steps:
        action = controller(obs)
        if action is None:
            break
        commands.append(np.asarray(action, np.float64))
        obs, _r, term, trunc, info = env.step(action)
        site.append(u.data.site_xpos[u.world.robot.grasp_site].copy())
        if term or trunc:
            break
    return np.array(site), np.array(commands), info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy")
    p.add_argument("seeds", help="A:B")
    p.add_argument("--split", default="train")
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--out", help="also write the rows here")
    a = p.parse_args()
    policy = StatePolicy.from_pretrained(a.policy)
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=a.max_steps))
    lo, hi = (int(x) for x in a.seeds.split(":"))
    rows = []
    for seed in range(lo, hi):
        expert = _Expert()
        e_site, e_cmd, e_info = _run(env, seed, a.split, expert, a.max_steps)
        p_site, p_cmd, p_info = _run(env, seed, a.split, _Chunks(policy), a.max_steps)
        n = min(len(e_site), len(p_site))
        hand = np.linalg.norm(e_site[:n] - p_site[:n], axis=1) * 100
        arm = np.abs(e_cmd[:n, :N_ARM] - p_cmd[:n, :N_ARM]).max(1)
        at = [min(k, n - 1) for k in (*STEPS, len(p_site) - 1)]
        rows.append(
            {
                "seed": seed,
                "expert_success": bool(e_info.get("is_success")),
                "policy_success": bool(p_info.get("is_success")),
                "policy_failure": p_info.get("failure"),
                "policy_steps": len(p_site),
                "expert_phase_at_end": expert.phases[min(len(p_site), len(expert.phases)) - 1],
                "hand_gap_cm": [round(float(hand[k]), 1) for k in at],
                "arm_gap_rad": [round(float(arm[k]), 3) for k in at],
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    if a.out:
        atomic_write_json(a.out, {"policy": a.policy, "steps": [*STEPS, "end"], "rows": rows})


if __name__ == "__main__":
    main()
