"""Screen robot mountings: how many side-grasp entries through the shelf front the arm can make.

For each grasp point on a grid over the target workspace (every layer), it runs the expert's
path with the same online IK (``ArmIK`` with the shelf-collision limit): a point in front of
the shelf, a point inside beside the target, then the grasp point, in 1 cm steps. An entry
counts when every waypoint is reached within 1 cm and the robot never touches the shelf.

    python tools/reach_map.py '[0.15, 0, 0.45]' '[0.05, 0, 0.40]'
"""

from __future__ import annotations

import json
import sys

import numpy as np

from spacedex.expert.ik import ArmIK
from spacedex.expert.side_grasp import SIDE_ROTATION, SideGraspConfig
from spacedex.sim.config import SimConfig
from spacedex.sim.robot import N_ARM, home_qpos
from spacedex.sim.shelf import BOARD_TOPS

XS = (0.43, 0.48, 0.53, 0.58, 0.62)
YS = (-0.25, -0.12, 0.0, 0.1, 0.22)
HEIGHT = 0.07  # grasp height above the board


def entry(ik: ArmIK, free: ArmIK, front_x: float, goal: np.ndarray, seeds) -> tuple[bool, float]:
    out = np.array([front_x - 0.06, goal[1] - 0.04, goal[2]])
    best = min((free.solve(s, out, SIDE_ROTATION, iterations=200) for s in seeds),
               key=lambda r: r.position_error)  # fmt: skip
    if best.position_error > 0.01:
        return False, np.nan
    q, clearance = best.q, ik.shelf_distance_at(best.q)
    pos = out
    for wp in (np.array([goal[0], goal[1] - 0.04, goal[2]]), goal):
        n = max(1, int(np.ceil(np.linalg.norm(wp - pos) / 0.01)))
        for k in range(1, n + 1):
            r = ik.solve(q, pos + (wp - pos) * k / n, SIDE_ROTATION, iterations=6)
            q = r.q
            clearance = min(clearance, r.min_shelf_distance)
        pos = wp
        r = ik.solve(q, wp, SIDE_ROTATION, iterations=60)
        q = r.q
        if r.position_error > 0.01:
            return False, clearance
    return clearance > 0.0, clearance


def screen(base) -> dict:
    cfg = SimConfig(robot_base=tuple(base))
    ik, free = ArmIK("oak_plain", cfg), ArmIK(None, cfg)
    seeds = [home_qpos()]
    nominal = home_qpos()
    nominal[:N_ARM] = SideGraspConfig().nominal_arm
    seeds.append(nominal)
    per_layer = {}
    for layer, board in enumerate(BOARD_TOPS, start=1):
        ok = []
        for x in XS:
            for y in YS:
                ok.append(
                    entry(ik, free, cfg.shelf_front_x, np.array([x, y, board + HEIGHT]), seeds)[0]
                )
        per_layer[layer] = np.asarray(ok).reshape(len(XS), len(YS)).astype(int).tolist()
    total = sum(np.sum(v) for v in per_layer.values())
    return {"base": list(base), "reachable": int(total), "of": 3 * len(XS) * len(YS),
            "per_layer": per_layer}  # fmt: skip


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(json.dumps(screen(json.loads(arg))), flush=True)
