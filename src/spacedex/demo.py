"""``make demo``: one simulated scene, a scripted grasp from the shelf, an mp4 and a summary.

The default scene (seed 3 on the bottom layer: a wide red bottle) is one where the scripted
side grasp (``spacedex.expert.side_grasp``, online IK + tactile-stopped closing) succeeds; it
succeeds on 13 of 36 probe scenes overall (docs/expert.md). Everything runs through the
Gymnasium environment, so the video shows real physics, contacts and the four camera views.
``--scripted-reach`` runs the older open-loop IK reach instead. The full agent (planner +
trained controller) replaces this once a trained checkpoint ships.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from spacedex.io import atomic_write_bytes, atomic_write_json
from spacedex.sim.config import SimConfig

# Hand pose for entering a shelf: fingers forward (+x), palm facing +y, thumb up.
ENTRY_ROTATION = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def scripted_reach(env, seconds_per_segment: float = 1.5) -> list[np.ndarray]:
    """Joint-space waypoints from the current pose to just in front of the goal object."""
    from spacedex.expert.ik import ArmIK
    from spacedex.sim.robot import home_qpos

    w = env.unwrapped.world
    target = w.scene.objects[0]
    cfg = env.unwrapped.cfg
    ik = ArmIK(w.scene.shelf_variant, cfg)
    x, y, z = target.position
    clearance = float(target.extents[0]) / 2 + 0.06
    q0 = home_qpos()
    waypoints = [q0]
    for point in ((cfg.shelf_front_x - 0.08, y, z), (x - clearance, y, z)):
        result = ik.solve(waypoints[-1], np.array(point), ENTRY_ROTATION, iterations=300)
        waypoints.append(result.q)
    n = max(1, round(seconds_per_segment * cfg.control_hz))
    plan = []
    for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
        for s in np.linspace(0.0, 1.0, n, endpoint=False):
            u = 0.5 - 0.5 * np.cos(np.pi * s)  # smooth start and stop
            plan.append((1 - u) * a + u * b)
    plan.extend([waypoints[-1]] * n)
    return plan


def run_demo(
    out: str | Path,
    *,
    seed: int = 3,
    layer: int | None = 1,
    cfg: SimConfig | None = None,
    steps: int | None = None,
    scripted_reach_only: bool = False,
) -> dict[str, Any]:
    import imageio.v2 as imageio
    import imageio.v3 as iio

    from spacedex.expert.side_grasp import SideGrasp
    from spacedex.sim.env import TieredShelfGraspEnv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = cfg or SimConfig()
    env = TieredShelfGraspEnv(cfg, render_mode="rgb_array")
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed, options={"layer": layer} if layer else None)
    if scripted_reach_only:
        plan = scripted_reach(env)
        n_steps = len(plan) if steps is None else min(steps, len(plan))
        next_action = iter(plan).__next__
    else:
        policy = SideGrasp()
        policy.reset(env)
        n_steps = cfg.max_steps if steps is None else steps
    frames = [env.render()]
    max_force = 0.0
    tactile_peak = np.zeros(5)
    for _ in tqdm(range(n_steps), desc="demo", unit="step"):
        action = next_action() if scripted_reach_only else policy.act(obs)
        obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        frames.append(env.render())
        max_force = max(max_force, info["shelf_contact_force"])
        tactile_peak = np.maximum(tactile_peak, obs["tactile"])
        if terminated or truncated:
            break
    video = out / "demo.mp4"
    tmp = out / ".demo.tmp.mp4"
    imageio.mimwrite(tmp, frames, fps=int(cfg.control_hz), macro_block_size=8)
    tmp.replace(video)
    atomic_write_bytes(out / "last_frame.png", iio.imwrite("<bytes>", frames[-1], extension=".png"))
    summary = {
        "seed": seed,
        "instruction": obs["instruction"],
        "target": info["target"],
        "category": info["category"],
        "layer": info["layer"],
        "shelf_variant": info["shelf_variant"],
        "motion": "scripted IK reach" if scripted_reach_only else "scripted side grasp",
        "success": info["is_success"],
        "failure": info["failure"],
        "steps": info["steps"],
        "goal_lift_m": round(info["goal_lift"], 4),
        "peak_tactile_n": dict(
            zip(
                ("thumb", "index", "middle", "ring", "little"),
                np.round(tactile_peak, 2).tolist(),
                strict=True,
            )
        ),
        "max_shelf_contact_force_n": round(max_force, 3),
        "wall_time_s": round(time.perf_counter() - t0, 2),
        "video": str(video),
    }
    atomic_write_json(out / "summary.json", summary)
    env.close()
    return summary
