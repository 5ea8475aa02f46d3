"""Kinematic model of the hand for grasp synthesis: grasp modes and finger sample points.

The points are read from the compiled robot (forward kinematics in the hand frame), so grasp
synthesis follows any change to the hand's geometry in ``spacedex.sim.robot``.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from spacedex.errors import InputError
from spacedex.sim.robot import (
    FINGER_RADIUS,
    FINGERS,
    HAND_JOINTS,
    N_ARM,
    PALM_HALF,
    RobotIndex,
    add_robot,
)

# Hand joint slices per finger in the 15-D hand vector (thumb first, as in HAND_JOINTS).
FINGER_SLICES = tuple(slice(3 * i, 3 * i + 3) for i in range(len(FINGERS)))
GRASP_SITE_IN_HAND = np.array([0.045, 0.0, 0.085])
PALM_FACE_X = PALM_HALF[0]


@dataclasses.dataclass(frozen=True)
class GraspMode:
    """A pre-shape (open, entering the shelf) and the fully closed shape it closes towards."""

    name: str
    preshape: tuple[float, ...]  # 15 hand joint angles, rad
    closed: tuple[float, ...]


def _mode(name: str, thumb_pre, finger_pre, thumb_closed, finger_closed) -> GraspMode:
    return GraspMode(
        name,
        tuple(thumb_pre) + tuple(finger_pre) * 4,
        tuple(thumb_closed) + tuple(finger_closed) * 4,
    )


# Side grasps: fingers point into the shelf, the palm rests on the object's side, the fingers wrap
# its far side and the opposed thumb its near side. Modes differ in opposition and curl.
GRASP_MODES: dict[str, GraspMode] = {
    m.name: m
    for m in (
        _mode("power", (1.0, 0.0, 0.0), (0.05, 0.05, 0.0), (1.6, 1.0, 1.1), (1.6, 1.6, 1.3)),
        _mode("wrap", (1.25, 0.0, 0.0), (0.15, 0.1, 0.05), (1.6, 1.1, 1.2), (1.6, 1.7, 1.4)),
        _mode("pinch", (1.3, 0.1, 0.1), (0.2, 0.15, 0.1), (1.6, 1.0, 1.0), (1.4, 1.2, 1.0)),
        _mode("lateral", (0.4, 0.0, 0.0), (0.1, 0.1, 0.05), (1.0, 0.9, 1.0), (1.6, 1.5, 1.2)),
    )
}
CATEGORY_MODES: dict[str, tuple[str, ...]] = {
    "cuboid": ("power", "lateral"),
    "cylinder": ("wrap", "power"),
    "deformable": ("pinch", "power"),
    "spherical": ("wrap", "power"),
}


def modes_for(category: str) -> tuple[GraspMode, ...]:
    if category not in CATEGORY_MODES:
        raise InputError(f"unknown category {category!r}; expected one of {sorted(CATEGORY_MODES)}")
    return tuple(GRASP_MODES[n] for n in CATEGORY_MODES[category])


@functools.lru_cache(maxsize=1)
def _hand_model() -> tuple[mujoco.MjModel, RobotIndex]:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_robot(spec, (0.0, 0.0, 0.45))
    model = spec.compile()
    return model, RobotIndex.from_model(model)


def robot_signature() -> str:
    """Hash of the robot model's XML: cached priors are invalid once the robot changes."""
    import hashlib

    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_robot(spec, (0.0, 0.0, 0.45))
    spec.compile()
    return hashlib.sha256(spec.to_xml().encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class FingerPoints:
    """Sample points of every finger in the hand frame along a closing sweep.

    ``points[k, f]`` holds the finger ``f``'s points (P, 3) at sweep step ``k``; ``radius`` the
    distance from each point to the finger's surface.
    """

    s: np.ndarray  # (K,) closing fraction 0..1
    points: np.ndarray  # (K, 5, P, 3)
    radius: np.ndarray  # (P,)


def _finger_geoms(model: mujoco.MjModel) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {f: [] for f in FINGERS}
    for g in range(model.ngeom):
        name = model.geom(g).name
        for f in FINGERS:
            if name.startswith(f"{f}_") and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                out[f].append(g)
    return out


def finger_points(mode: GraspMode, steps: int = 32, per_phalanx: int = 4) -> FingerPoints:
    """Forward kinematics of the fingers from the pre-shape to the closed shape."""
    model, robot = _hand_model()
    data = mujoco.MjData(model)
    geoms = _finger_geoms(model)
    s = np.linspace(0.0, 1.0, steps)
    pre, closed = np.asarray(mode.preshape), np.asarray(mode.closed)
    along = np.linspace(0.0, 1.0, per_phalanx)
    pts = []
    radius = None
    for sk in s:
        data.qpos[:] = 0.0
        data.qpos[robot.qpos[N_ARM:]] = pre + sk * (closed - pre)
        mujoco.mj_kinematics(model, data)
        hand_r = data.xmat[robot.hand_body].reshape(3, 3)
        hand_p = data.xpos[robot.hand_body]
        per_finger = []
        for f in FINGERS:
            fp, rad = [], []
            for g in geoms[f]:
                r_g = data.geom_xmat[g].reshape(3, 3)
                c = data.geom_xpos[g]
                half = model.geom_size[g][1]
                for a in along:
                    local = np.array([0.0, 0.0, (2 * a - 1) * half])
                    fp.append(hand_r.T @ (c + r_g @ local - hand_p))
                    rad.append(model.geom_size[g][0])
            per_finger.append(fp)
            radius = np.array(rad)
        pts.append(per_finger)
    return FingerPoints(s, np.asarray(pts), radius)


def palm_points(n: int = 5) -> np.ndarray:
    """Points on the palm's front face (hand +x), hand frame, (n*n, 3)."""
    ys = np.linspace(-PALM_HALF[1], PALM_HALF[1], n) * 0.9
    zs = np.linspace(0.0, 2 * PALM_HALF[2], n) * 0.9 + 0.005
    return np.array([[PALM_FACE_X, y, z] for y in ys for z in zs])


def hand_volume_points(q_hand: np.ndarray) -> np.ndarray:
    """Points filling the hand (palm box and finger axes) at a hand configuration, hand frame.
    Every point lies at most ``HAND_POINT_RADIUS`` inside the hand's surface."""
    model, robot = _hand_model()
    data = mujoco.MjData(model)
    data.qpos[robot.qpos[N_ARM:]] = q_hand
    mujoco.mj_kinematics(model, data)
    hand_r = data.xmat[robot.hand_body].reshape(3, 3)
    hand_p = data.xpos[robot.hand_body]
    out = []
    for x in (-PALM_HALF[0], PALM_HALF[0]):
        for y in np.linspace(-PALM_HALF[1], PALM_HALF[1], 4):
            for z in np.linspace(0, 2 * PALM_HALF[2], 4):
                out.append([x, y, z])
    for g in _finger_geoms(model).values():
        for gi in g:
            r_g = data.geom_xmat[gi].reshape(3, 3)
            half = model.geom_size[gi][1]
            for a in np.linspace(-1, 1, 3):
                out.append(hand_r.T @ (data.geom_xpos[gi] + r_g @ [0, 0, a * half] - hand_p))
    return np.asarray(out)


HAND_POINT_RADIUS = FINGER_RADIUS + 0.002
assert len(HAND_JOINTS) == 15
