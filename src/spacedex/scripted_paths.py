"""The agent's scripted arm paths: carrying a removed blocker out of the shelf and aside, the
retreat from an abandoned removal, and the way home. Each is a list of joint targets along
straight Cartesian lines, solved by IK seeded step by step on the robot's kinematic model
with the shelf (``spacedex.expert.ik``); the agent executes them (``SpaceDexAgent``).

Straight lines, not joint blends: a joint-space blend between far-apart poses sweeps the hand
and the held object through the boards (docs/evaluation.md, "The agent").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from spacedex.errors import InputError

N_ARM = 7


def with_hand(q: np.ndarray, hand: np.ndarray) -> np.ndarray:
    """A copy of joint vector ``q`` with its hand joints set to ``hand``."""
    q = q.copy()
    q[N_ARM:] = hand
    return q


def home_posture(n: int) -> np.ndarray:
    """The robot's home joints (arm and open hand); ``n`` is the robot's joint count."""
    from spacedex.sim.robot import home_qpos

    q = np.asarray(home_qpos(), np.float64)
    if len(q) != n:
        raise InputError(f"robot has {n} joints; the home posture has {len(q)}")
    return q.copy()


def open_hand(n: int) -> np.ndarray:
    """The hand joints of the home posture (open)."""
    return home_posture(n)[N_ARM:]


def straight_line(start: np.ndarray, end: np.ndarray, step_m: float) -> np.ndarray:
    """Points from ``start`` (excluded) to ``end`` (included), at most ``step_m`` apart."""
    n = max(1, int(np.ceil(np.linalg.norm(end - start) / step_m)))
    return start + (end - start) * (np.arange(1, n + 1) / n)[:, None]


def turn(start: np.ndarray, end: np.ndarray, n: int) -> np.ndarray:
    """(n, 3, 3): rotations from ``start`` (excluded) to ``end`` (included) along the shortest
    arc, evenly spaced (scipy's Slerp)."""
    from scipy.spatial.transform import Rotation, Slerp

    both = Rotation.from_matrix(np.stack([start, end]))
    return Slerp([0.0, 1.0], both)(np.arange(1, n + 1) / n).as_matrix()


def release_point(release: Sequence[float], held: np.ndarray) -> np.ndarray:
    """``release`` on the side of the shelf the held object is on: carried across the shelf's
    front from the far half, the arm's IK path stalled mid-way in front of the boards (unseen
    trials 3 and 13: 11 of 24 blocked trials failed while placing aside)."""
    point = np.asarray(release, float).copy()
    point[1] = abs(point[1]) * (1.0 if held[1] > 0 else -1.0)
    return point


def pullout_point(pos: np.ndarray, front_x: float, pullout_x: float) -> np.ndarray:
    """``pullout_x`` in front of the shelf's open face (at x ``front_x``), at the site's height
    (1 cm up) and y; a site already further out stays at its x."""
    return np.array([min(pos[0], front_x - pullout_x), pos[1], pos[2] + 0.01])


def ik_path(
    ik: Any, q: np.ndarray, points: np.ndarray, rot: np.ndarray, posture: np.ndarray | None = None
) -> list[np.ndarray]:
    """Joints along ``points`` (site positions) with IK seeded step by step from joints ``q``,
    the hand as it is in ``q``; ``rot`` is one orientation or one per point; ``posture``, if
    given, the joints the IK's null space is pulled toward (else each seed's)."""
    from spacedex.expert.ik import solve_path

    path, _ = solve_path(ik, q, points, rot, iterations=8, posture=posture)
    return [with_hand(p, q[N_ARM:]) for p in path]


def line_home(
    ik: Any, q: np.ndarray, step_m: float, turning: bool, toward_home: bool = False
) -> list[np.ndarray]:
    """From joints ``q`` along a line to home's site, the hand as it is in ``q``. The line
    starts at ``q``'s own site pose (by the kinematic model), not at a point a previous motion
    was asked to reach: from an unreached corner that point lay up to 13 cm from the hand, and
    the IK's jump toward it swung the fingertips into a board (val-100 trials 37, 50, 60). A
    joint blend from outside the shelf swept the fingertips into the
    boards' front edges (unseen trials 3, 11, 13 and 24). With ``turning`` the hand turns to
    home's orientation along the way; asked for it at the first point, the IK can turn the
    wrist by 5 rad in one step. With ``toward_home`` the IK's null space is pulled toward
    home's joints, so the line ends on home's elbow branch, not only at its site: from another
    branch the rate-limited joint blend home took 39 steps instead of 20."""
    start, rot = ik.site_poses(q)
    home = home_posture(len(q))
    home_pos, home_rot = ik.site_poses(home)
    line = straight_line(start, home_pos, step_m)
    rots = turn(rot, home_rot, len(line)) if turning else home_rot
    return ik_path(ik, q, line, rots, with_hand(home, q[N_ARM:]) if toward_home else None)


def carry_aside(
    ik: Any,
    q: np.ndarray,
    pos: np.ndarray,
    rot: np.ndarray,
    out: np.ndarray,
    release: np.ndarray,
    step_m: float,
) -> list[np.ndarray]:
    """From joints ``q`` holding an object (site at ``pos``, rotation ``rot``): straight out of
    the shelf to ``out``, sideways at that height, then up or down to ``release``, the hand
    held as in ``q``. Sideways first: rising or dropping in front of the shelf, the fingertips
    (10 cm ahead of the grasp site, which the arm cannot pull further back) caught the board
    above's front edge."""
    beside = np.array([release[0], release[1], out[2]])
    waypoints: list[np.ndarray] = []
    seed, start = q, pos
    for point in (out, beside, release):
        waypoints += ik_path(ik, seed, straight_line(start, point, step_m), rot)
        # The next line starts where this one ended, not where it was asked to end (as the
        # line home does; see line_home).
        seed, start = waypoints[-1], ik.site_poses(waypoints[-1])[0]
    return waypoints
