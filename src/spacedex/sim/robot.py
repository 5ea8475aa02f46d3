"""The robot: a 7-DoF arm of the RM75-B class and a 15-DoF five-finger hand, built from primitives.

Kinematics in the zero pose: the arm stands straight up along +z and alternates yaw (z) and
pitch (y) joints (an S-R-S layout like the RM75-B). The hand extends the arm's axis: fingers point
along the hand's local +z, the palm faces local +x, and positive finger flexion curls the fingers
towards the palm side. Every link carries collision geometry, because arm–shelf collisions are a
failure class the paper counts.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

FINGERS = ("thumb", "index", "middle", "ring", "little")
ARM_JOINTS = tuple(f"arm_j{i}" for i in range(1, 8))
HAND_JOINTS = (
    "thumb_rot", "thumb_mcp", "thumb_ip",
    "index_mcp", "index_pip", "index_dip",
    "middle_mcp", "middle_pip", "middle_dip",
    "ring_mcp", "ring_pip", "ring_dip",
    "little_mcp", "little_pip", "little_dip",
)  # fmt: skip
JOINTS = ARM_JOINTS + HAND_JOINTS
N_ARM, N_HAND = len(ARM_JOINTS), len(HAND_JOINTS)
TAXELS_PER_FINGER = 4
ROBOT_CONTYPE = 2
ROBOT_BASE = (
    -0.05,
    0.0,
    0.38,
)  # 0.43 m before the shelf, shoulder at layer-2 height (docs/world.md)

ROBOT_RGBA = (0.82, 0.84, 0.88, 1.0)
JOINT_RGBA = (0.25, 0.27, 0.32, 1.0)
HAND_RGBA = (0.2, 0.22, 0.25, 1.0)
TAXEL_RGBA = (0.9, 0.55, 0.15, 1.0)


@dataclasses.dataclass(frozen=True)
class ArmJoint:
    name: str
    axis: tuple[float, float, float]
    limit_deg: float
    kp: float  # N·m/rad
    torque: float  # N·m, actuator force limit
    link: float  # length of the link that follows this joint, m


# RM75-B-class limits and rated torques; link lengths give ~0.6 m shoulder-to-flange reach.
ARM = (
    ArmJoint("arm_j1", (0, 0, 1), 178, 900, 60, 0.0),
    ArmJoint("arm_j2", (0, 1, 0), 130, 900, 60, 0.0),
    ArmJoint("arm_j3", (0, 0, 1), 178, 500, 30, 0.28),
    ArmJoint("arm_j4", (0, 1, 0), 135, 500, 30, 0.0),
    ArmJoint("arm_j5", (0, 0, 1), 178, 200, 10, 0.26),
    ArmJoint("arm_j6", (0, 1, 0), 128, 200, 10, 0.0),
    ArmJoint("arm_j7", (0, 0, 1), 360, 120, 10, 0.085),
)
BASE_HEIGHT = 0.24  # base flange to shoulder (j2) axis
WRIST_TO_SITE = 0.17  # m from the wrist (j6) axis to grasp_site along a level hand
ARM_RADIUS = 0.042

# Finger layout on the palm (hand frame): base position, phalanx lengths, flexion limits (rad).
PALM_HALF = (0.014, 0.044, 0.048)  # x (thickness), y (width), z (length)
FINGER_RADIUS = 0.0085
LONG_FINGERS = {
    "index": ((0.0, 0.031, 0.098), (0.044, 0.026, 0.022)),
    "middle": ((0.0, 0.010, 0.100), (0.047, 0.028, 0.023)),
    "ring": ((0.0, -0.011, 0.098), (0.044, 0.026, 0.022)),
    "little": ((0.0, -0.031, 0.092), (0.036, 0.022, 0.020)),
}
FLEX_LIMITS = ((-0.1, 1.6), (0.0, 1.7), (0.0, 1.4))
THUMB_BASE = (0.016, 0.012, 0.010)  # on the palm face, at its wrist end
THUMB_LENGTHS = (0.040, 0.032, 0.026)  # metacarpal, proximal, distal
THUMB_LIMITS = ((-0.8, 0.8), (-0.3, 1.3), (0.0, 1.3))
HAND_KP, HAND_KV, HAND_TORQUE = 2.5, 0.03, 0.8


def _quat_from_axes(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Quaternion of a frame whose x and z axes are given (z kept, x made orthogonal)."""
    z = z / np.linalg.norm(z)
    x = x - np.dot(x, z) * z
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, z]).ravel())
    return q


def _add_joint(body, name, axis, lo, hi, damping, armature):
    j = body.add_joint()
    j.name = name
    j.type = mujoco.mjtJoint.mjJNT_HINGE
    j.axis = axis
    j.range = (lo, hi)
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.damping = (damping, 0.0, 0.0)
    j.armature = armature
    return j


def _capsule(body, name, length, radius, rgba, density=1200.0, start=0.0):
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = (0, 0, start, 0, 0, length)
    g.size = (radius, 0, 0)
    g.rgba = rgba
    g.density = density
    return g


def _add_fingertip_taxels(body, finger: str, length: float) -> None:
    """Four taxel pads in a 2×2 grid on the palmar (+x) face near the tip, each with a site
    whose frame is (normal = +x, shear1 = along the finger, shear2 = across)."""
    # The pads stand proud of the phalanx so contacts land on them, not on the capsule.
    half = (0.0022, 0.0044, 0.0042)
    x = FINGER_RADIUS + half[0] - 0.0012
    for k, (dz, dy) in enumerate(
        ((-0.0046, 0.0046), (-0.0046, -0.0046), (0.0046, 0.0046), (0.0046, -0.0046))
    ):
        g = body.add_geom()
        g.name = f"{finger}_taxel{k}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = half
        g.pos = (x, dy, length - 0.011 + dz)
        g.rgba = TAXEL_RGBA
        g.condim = 4
        g.friction = (1.0, 0.01, 0.001)
        g.density = 800.0
        s = body.add_site()
        s.name = f"{finger}_taxel{k}"
        s.type = mujoco.mjtGeom.mjGEOM_BOX
        s.size = half
        s.pos = g.pos
        s.group = 4


def _add_long_finger(palm, finger: str, base, lengths) -> None:
    parent = palm
    pos = base
    for i, (length, (lo, hi), joint) in enumerate(
        zip(lengths, FLEX_LIMITS, ("mcp", "pip", "dip"), strict=True)
    ):
        b = parent.add_body()
        b.name = f"{finger}_{i + 1}"
        b.pos = pos
        _add_joint(b, f"{finger}_{joint}", (0, 1, 0), lo, hi, 0.02, 0.0008)
        g = _capsule(b, f"{finger}_{i + 1}_geom", length, FINGER_RADIUS, HAND_RGBA, density=900)
        g.condim = 4
        g.friction = (1.0, 0.01, 0.001)
        parent, pos = b, (0, 0, length)
    _add_fingertip_taxels(parent, finger, lengths[-1])


def _add_thumb(palm) -> None:
    base = palm.add_body()
    base.name = "thumb_0"
    base.pos = THUMB_BASE
    # The thumb stands out of the palm face at the wrist end and flexes towards the fingertips,
    # so an object held in front of the palm is clamped between thumb and curled fingers.
    # thumb_rot swings it across the palm (about the finger axis).
    _add_joint(base, "thumb_rot", (0, 0, 1), *THUMB_LIMITS[0], 0.02, 0.0008)
    knuckle = base.add_geom()
    knuckle.name = "thumb_0_geom"
    knuckle.type = mujoco.mjtGeom.mjGEOM_SPHERE
    knuckle.size = (FINGER_RADIUS + 0.003, 0, 0)
    knuckle.rgba = HAND_RGBA
    knuckle.density = 900
    direction = np.array([1.0, 0.0, 0.25])
    quat = _quat_from_axes(np.array([-0.25, 0.0, 1.0]), direction)
    parent = base
    names = ("thumb_mcp", "thumb_ip", None)
    for i, length in enumerate(THUMB_LENGTHS):
        b = parent.add_body()
        b.name = f"thumb_{i + 1}"
        if i == 0:
            b.quat = quat
        else:
            b.pos = (0, 0, THUMB_LENGTHS[i - 1])
            _add_joint(b, names[i - 1], (0, 1, 0), *THUMB_LIMITS[i], 0.02, 0.0008)
        g = _capsule(
            b, f"thumb_{i + 1}_geom", length, FINGER_RADIUS + 0.0008, HAND_RGBA, density=900
        )
        g.condim = 4
        g.friction = (1.0, 0.01, 0.001)
        parent = b
    _add_fingertip_taxels(parent, "thumb", THUMB_LENGTHS[-1])


def _add_hand(flange, wrist_fovy: float) -> None:
    hand = flange.add_body()
    hand.name = "hand"
    hand.pos = (0, 0, ARM[-1].link)
    palm = hand.add_geom()
    palm.name = "palm"
    palm.type = mujoco.mjtGeom.mjGEOM_BOX
    palm.size = PALM_HALF
    palm.pos = (0, 0, PALM_HALF[2])
    palm.rgba = HAND_RGBA
    palm.density = 1100
    palm.condim = 4
    # Point between the fingers and the palm where a grasped object sits; the expert targets it.
    site = hand.add_site()
    site.name = "grasp_site"
    site.pos = (0.045, 0.0, 0.085)
    site.size = (0.006, 0, 0)
    site.rgba = (0, 1, 0, 0.4)
    site.group = 4
    cam = hand.add_camera()
    cam.name = "wrist"
    cam.fovy = wrist_fovy
    cam.pos = (0.03, 0.0, -0.015)
    # Looks along the fingers (-z of a MuJoCo camera is its view axis), tilted towards the palm side.
    view = np.array([0.35, 0.0, 1.0])
    up = np.array([0.0, 1.0, 0.0])  # image up = thumb side, world up in the shelf-entry pose
    cam.quat = _quat_from_axes(np.cross(up, -view), -view)
    _add_thumb(hand)
    for finger, (base, lengths) in LONG_FINGERS.items():
        _add_long_finger(hand, finger, base, lengths)


def add_robot(spec: mujoco.MjSpec, base_pos=ROBOT_BASE, *, wrist_fovy: float = 90.0) -> None:
    """Add the pedestal, arm, hand, the 22 position actuators and the wrist camera to ``spec``."""
    spec.compiler.degree = False  # every angle in SpaceDex is in radians
    world = spec.worldbody
    ped = world.add_geom()
    ped.name = "pedestal"
    ped.type = mujoco.mjtGeom.mjGEOM_BOX
    ped.size = (0.12, 0.12, base_pos[2] / 2)
    ped.pos = (base_pos[0], base_pos[1], base_pos[2] / 2)
    ped.rgba = (0.3, 0.3, 0.33, 1)

    base = world.add_body()
    base.name = "arm_base"
    base.pos = base_pos
    _capsule(base, "arm_base_geom", 0.05, 0.065, JOINT_RGBA)

    parent, offset = base, (0, 0, 0.0)
    for i, jnt in enumerate(ARM):
        b = parent.add_body()
        b.name = f"arm_link{i + 1}"
        b.pos = offset
        b.gravcomp = 1.0  # the real controller compensates gravity; position gains stay modest
        lim = math.radians(jnt.limit_deg)
        _add_joint(b, jnt.name, jnt.axis, -lim, lim, 1.5, 0.05 if i < 4 else 0.02)
        if i == 0:
            _capsule(b, "arm_link1_geom", BASE_HEIGHT, ARM_RADIUS + 0.01, ROBOT_RGBA, start=0.03)
            offset = (0, 0, BASE_HEIGHT)
        elif jnt.link > 0:
            _capsule(
                b, f"arm_link{i + 1}_geom", jnt.link, ARM_RADIUS if i < 5 else 0.036, ROBOT_RGBA
            )
            offset = (0, 0, jnt.link)
        else:
            # Pitch joints: a short sideways housing makes the joint visible and collidable.
            g = b.add_geom()
            g.name = f"arm_link{i + 1}_geom"
            g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            g.size = (ARM_RADIUS + 0.004, ARM_RADIUS + 0.004, 0)
            g.fromto = (0, -0.05, 0, 0, 0.05, 0)
            g.rgba = JOINT_RGBA
            g.density = 1200
            offset = (0, 0, 0)
        parent = b
    for b in _iter_bodies(parent):
        b.gravcomp = 1.0
    _add_hand(parent, wrist_fovy)
    for b in _iter_bodies(parent):
        b.gravcomp = 1.0

    # Robot geoms collide with the world (contype 1 / conaffinity 1 elsewhere) but not with each
    # other: neighbouring links overlap at their joints, and the hand cannot reach its own arm.
    for b in [base, *_iter_bodies(base)]:
        for g in b.geoms:
            g.contype, g.conaffinity = ROBOT_CONTYPE, 1
    ped.contype, ped.conaffinity = ROBOT_CONTYPE, 1

    for jnt in ARM:
        _add_position_actuator(spec, jnt.name, jnt.kp, 0.08 * jnt.kp, jnt.torque)
    for name in HAND_JOINTS:
        _add_position_actuator(spec, name, HAND_KP, HAND_KV, HAND_TORQUE)


def _iter_bodies(body):
    stack = [body]
    while stack:
        b = stack.pop()
        yield b
        stack.extend(b.bodies)


def _add_position_actuator(spec, joint: str, kp: float, kv: float, torque: float) -> None:
    a = spec.add_actuator()
    a.name = joint
    a.target = joint
    a.trntype = mujoco.mjtTrn.mjTRN_JOINT
    a.set_to_position(kp=kp, kv=kv)
    a.inheritrange = 1.0  # ctrl range = joint range
    a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    a.forcerange = (-torque, torque)


def home_qpos() -> np.ndarray:
    """Retracted ready pose: turned to the right, hand raised clear of the shelf and of the
    front camera's view, open."""
    q = np.zeros(len(JOINTS))
    q[:7] = [-1.0, -0.6, 0.0, 2.2, 0.0, -1.5, 0.0]
    return q


@dataclasses.dataclass(frozen=True)
class RobotIndex:
    """Addresses of the robot's joints, actuators, geoms and taxels in a compiled model."""

    qpos: np.ndarray
    qvel: np.ndarray
    actuators: np.ndarray
    geoms: np.ndarray
    taxel_geoms: np.ndarray  # (5, 4) geom ids, finger-major
    taxel_sites: np.ndarray  # (5, 4) site ids
    hand_body: int
    grasp_site: int
    ctrl_low: np.ndarray
    ctrl_high: np.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> RobotIndex:
        jid = [model.joint(n).id for n in JOINTS]
        base = model.body("arm_base").id

        def on_robot(b: int) -> bool:
            while b != 0:
                if b == base:
                    return True
                b = model.body_parentid[b]
            return False

        geoms = [g for g in range(model.ngeom) if on_robot(model.geom_bodyid[g])]
        geoms.append(model.geom("pedestal").id)
        act = np.array([model.actuator(n).id for n in JOINTS])
        return cls(
            qpos=np.array([model.jnt_qposadr[j] for j in jid]),
            qvel=np.array([model.jnt_dofadr[j] for j in jid]),
            actuators=act,
            geoms=np.array(sorted(geoms)),
            taxel_geoms=np.array(
                [
                    [model.geom(f"{f}_taxel{k}").id for k in range(TAXELS_PER_FINGER)]
                    for f in FINGERS
                ]
            ),
            taxel_sites=np.array(
                [
                    [model.site(f"{f}_taxel{k}").id for k in range(TAXELS_PER_FINGER)]
                    for f in FINGERS
                ]
            ),
            hand_body=model.body("hand").id,
            grasp_site=model.site("grasp_site").id,
            ctrl_low=model.actuator_ctrlrange[act, 0].copy(),
            ctrl_high=model.actuator_ctrlrange[act, 1].copy(),
        )
