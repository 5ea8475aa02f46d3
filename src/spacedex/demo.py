"""``make demo``: one simulated scene, a scripted reach into the shelf, an mp4 and a summary.

The reach is planned with arm IK through two waypoints (in front of the target's layer, then
just in front of the target) and executed open-loop through the Gymnasium environment, so the
video shows real physics, contacts and the four camera views.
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
    out: str | Path, *, seed: int = 3, cfg: SimConfig | None = None, steps: int | None = None
) -> dict[str, Any]:
    import imageio.v2 as imageio

    from spacedex.sim.env import TieredShelfGraspEnv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = cfg or SimConfig()
    env = TieredShelfGraspEnv(cfg, render_mode="rgb_array")
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    plan = scripted_reach(env)
    if steps is not None:
        plan = plan[:steps]
    frames = [env.render()]
    max_force = 0.0
    for action in tqdm(plan, desc="demo", unit="step"):
        obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        frames.append(env.render())
        max_force = max(max_force, info["shelf_contact_force"])
        if terminated or truncated:
            break
    video = out / "demo.mp4"
    tmp = out / ".demo.tmp.mp4"
    imageio.mimwrite(tmp, frames, fps=int(cfg.control_hz), macro_block_size=8)
    tmp.replace(video)
    import imageio.v3 as iio

    atomic_write_bytes(out / "last_frame.png", iio.imwrite("<bytes>", frames[-1], extension=".png"))
    summary = {
        "seed": seed,
        "instruction": obs["instruction"],
        "target": info["target"],
        "layer": info["layer"],
        "shelf_variant": info["shelf_variant"],
        "steps": info["steps"],
        "failure": info["failure"],
        "max_shelf_contact_force_n": round(max_force, 3),
        "wall_time_s": round(time.perf_counter() - t0, 2),
        "video": str(video),
        "note": "scripted IK reach only; the full agent replaces this once the controller lands",
    }
    atomic_write_json(out / "summary.json", summary)
    env.close()
    return summary
