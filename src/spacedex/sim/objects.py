"""Procedurally generated graspable objects: registry, MuJoCo builders and deformation measure.

Four categories from the paper's Table I. Each object comes from a shape template (a size and
form of one kind, e.g. "soda can") and a colour; a fixed-seed jitter gives every instance its
own exact size and hue, so the registry is deterministic. Train and unseen objects use disjoint
(shape, colour) combinations, and some shapes appear only in the unseen split.

Deformables (bag, carton) are closed 2-D flex shells whose vertices ride on radial slide joints
of a root body: the shell's membrane/bending elasticity gives dents and bulges, and the radial
joint springs stand in for the contents (air, juice). The springs are elasto-plastic
(``springyield``), so an excessive squeeze leaves the object permanently crushed.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import zlib
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from spacedex.errors import InputError
from spacedex.sim.config import CATEGORIES, SPLITS

KINDS = ("box", "cube", "bottle", "can", "bag", "carton", "fruit")
OBJECT_PRIORITY = 1  # objects' contact parameters win over the shelf's and the hand's
REGISTRY_SEED = 20250101
SHELL_RADIUS = 0.002  # flex collision radius of deformables' walls
MAX_HEIGHT = 0.16  # m, every object leaves a hand's room under the lowest ceiling (0.22 m)


@dataclasses.dataclass(frozen=True)
class Part:
    """One rigid geom of an object, offset from the object's centre (upright bounding box)."""

    name: str
    type: str  # "box", "cylinder", "sphere", "ellipsoid"
    size: tuple[float, float, float]  # MuJoCo size parameters (half-sizes / radius, half-height)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def volume(self) -> float:
        a, b, c = self.size
        if self.type == "box":
            return 8 * a * b * c
        if self.type == "cylinder":
            return math.pi * a * a * 2 * b
        if self.type == "sphere":
            return 4 / 3 * math.pi * a**3
        return 4 / 3 * math.pi * a * b * c


@dataclasses.dataclass(frozen=True)
class Shell:
    """A closed box-shaped 2-D flex shell (deformables)."""

    count: tuple[int, int, int]  # vertices along x, y, z (surface grid)
    young: float  # Pa, membrane and bending stiffness of the wall
    thickness: float  # m, wall thickness
    poisson: float
    damping: float
    content_stiffness: float  # N/m per vertex, radial spring standing in for the contents
    content_yield: float  # m, radial spring travel beyond which the shell dents permanently
    core_fraction: float  # share of the mass on the root body (the rest on the vertices)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    key: str
    name: str
    category: str
    kind: str
    split: str
    shape: str  # shape template id, e.g. "soda_can"
    colour: str
    extents: tuple[float, float, float]  # full x, y, z size when upright on a board
    rgba: tuple[float, float, float, float]
    mass: float  # kg
    friction: tuple[float, float, float]  # sliding, torsional, rolling
    condim: int
    parts: tuple[Part, ...] = ()  # rigid geoms; empty for deformables
    shell: Shell | None = None  # deformables only

    @property
    def deformable(self) -> bool:
        return self.shell is not None

    @property
    def stackable(self) -> bool:
        """A flat-topped rigid cuboid that another object can rest on."""
        return self.category == "cuboid"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# -- catalogue --------------------------------------------------------------------------------

COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.78, 0.15, 0.13),
    "green": (0.22, 0.58, 0.25),
    "blue": (0.18, 0.33, 0.70),
    "yellow": (0.93, 0.80, 0.20),
    "orange": (0.93, 0.50, 0.13),
    "purple": (0.45, 0.22, 0.55),
    "white": (0.92, 0.92, 0.90),
    "black": (0.12, 0.12, 0.13),
    "brown": (0.48, 0.32, 0.18),
    "pink": (0.92, 0.55, 0.65),
    "teal": (0.15, 0.55, 0.55),
    "grey": (0.55, 0.55, 0.57),
    "silver": (0.75, 0.76, 0.78),
    "gold": (0.80, 0.65, 0.25),
}
_PACKAGING = ("red", "green", "blue", "yellow", "orange", "purple", "white", "black", "brown",
              "pink", "teal", "grey")  # fmt: skip
_METAL = ("red", "green", "blue", "yellow", "orange", "purple", "white", "black", "teal",
          "silver", "gold")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class _Shape:
    id: str
    kind: str
    name: str  # "{c}" is replaced by the colour word
    dims: tuple[float, float, float]  # full extents, upright
    colours: tuple[str, ...]
    unseen_only: bool = False


_SHAPES: tuple[_Shape, ...] = (
    # rigid cuboids
    _Shape("small_box", "box", "small {c} box", (0.05, 0.07, 0.09), _PACKAGING),
    _Shape("tall_box", "box", "tall {c} box", (0.05, 0.08, 0.15), _PACKAGING),
    _Shape("wide_box", "box", "wide {c} box", (0.06, 0.10, 0.11), _PACKAGING),
    _Shape("slim_box", "box", "slim {c} box", (0.04, 0.07, 0.13), _PACKAGING),
    _Shape("flat_box", "box", "flat {c} box", (0.07, 0.09, 0.05), _PACKAGING, unseen_only=True),
    _Shape("small_cube", "cube", "small {c} cube", (0.045,) * 3, _PACKAGING),
    _Shape("cube", "cube", "{c} cube", (0.055,) * 3, _PACKAGING),
    _Shape("large_cube", "cube", "large {c} cube", (0.07,) * 3, _PACKAGING),
    _Shape("medium_cube", "cube", "medium {c} cube", (0.062,) * 3, _PACKAGING, unseen_only=True),
    # rigid cylinders (diameter, diameter, height)
    _Shape("soda_can", "can", "{c} soda can", (0.066, 0.066, 0.122), _METAL),
    _Shape("short_can", "can", "short {c} can", (0.084, 0.084, 0.065), _METAL),
    _Shape("food_can", "can", "{c} food can", (0.074, 0.074, 0.105), _METAL),
    _Shape("slim_can", "can", "slim {c} can", (0.058, 0.058, 0.155), _METAL, unseen_only=True),
    _Shape("bottle", "bottle", "{c} bottle", (0.064, 0.064, 0.14), _METAL),
    _Shape("small_bottle", "bottle", "small {c} bottle", (0.054, 0.054, 0.12), _METAL),
    _Shape("wide_bottle", "bottle", "wide {c} bottle", (0.08, 0.08, 0.15), _METAL),
    _Shape(
        "tall_bottle", "bottle", "tall {c} bottle", (0.06, 0.06, 0.16), _METAL, unseen_only=True
    ),
    # deformables (flex shells)
    _Shape("juice_carton", "carton", "{c} juice carton", (0.06, 0.06, 0.12), _PACKAGING),
    _Shape("milk_carton", "carton", "{c} milk carton", (0.07, 0.07, 0.15), _PACKAGING),
    _Shape("small_carton", "carton", "small {c} carton", (0.055, 0.055, 0.09), _PACKAGING),
    _Shape(
        "wide_carton", "carton", "wide {c} carton", (0.09, 0.06, 0.11), _PACKAGING, unseen_only=True
    ),
    _Shape("snack_bag", "bag", "{c} snack bag", (0.05, 0.09, 0.14), _PACKAGING),
    _Shape("small_bag", "bag", "small {c} bag", (0.04, 0.07, 0.10), _PACKAGING),
    _Shape("coffee_bag", "bag", "{c} coffee bag", (0.06, 0.08, 0.15), _PACKAGING, unseen_only=True),
    # near-spherical fruit (natural colours only)
    _Shape("apple", "fruit", "{c} apple", (0.078, 0.078, 0.074), ("red", "green", "yellow")),
    _Shape("small_apple", "fruit", "small {c} apple", (0.066, 0.066, 0.062), ("red", "green")),
    _Shape("orange", "fruit", "orange", (0.08, 0.08, 0.078), ("orange",)),
    _Shape("mandarin", "fruit", "mandarin", (0.062, 0.062, 0.05), ("orange",)),
    _Shape("lemon", "fruit", "{c} lemon", (0.076, 0.056, 0.056), ("yellow", "green")),
    _Shape("lime", "fruit", "lime", (0.056, 0.056, 0.054), ("green",)),
    _Shape("peach", "fruit", "{c} peach", (0.074, 0.074, 0.07), ("orange", "pink")),
    _Shape("plum", "fruit", "{c} plum", (0.052, 0.052, 0.056), ("purple", "red")),
    _Shape("tomato", "fruit", "{c} tomato", (0.07, 0.07, 0.056), ("red", "orange", "yellow")),
    _Shape("kiwi", "fruit", "kiwi", (0.068, 0.054, 0.054), ("brown",)),
    _Shape("apricot", "fruit", "apricot", (0.05, 0.05, 0.048), ("orange",)),
    _Shape("pear", "fruit", "{c} pear", (0.064, 0.064, 0.09), ("green", "yellow", "brown"), True),
    _Shape("grapefruit", "fruit", "{c} grapefruit", (0.09, 0.09, 0.086), ("pink", "yellow"), True),
    _Shape("nectarine", "fruit", "nectarine", (0.068, 0.068, 0.064), ("red",), True),
)

_CATEGORY_OF_KIND = {
    "box": "cuboid",
    "cube": "cuboid",
    "bottle": "cylinder",
    "can": "cylinder",
    "bag": "deformable",
    "carton": "deformable",
    "fruit": "spherical",
}
# Per kind: density (kg/m^3 of the bounding volume), mass clip (kg), friction, condim.
_PHYSICS: dict[str, tuple[float, tuple[float, float], tuple[float, float, float], int]] = {
    "box": (220.0, (0.05, 0.5), (0.7, 0.003, 0.0), 4),  # filled cardboard boxes
    "cube": (450.0, (0.05, 0.5), (0.65, 0.003, 0.0), 4),  # wooden / foam toy cubes
    "can": (900.0, (0.2, 0.4), (0.5, 0.003, 2e-4), 6),  # full aluminium cans
    "bottle": (550.0, (0.15, 0.45), (0.6, 0.003, 3e-4), 6),  # part-filled plastic bottles
    "carton": (300.0, (0.08, 0.3), (0.45, 0.003, 0.0), 4),  # waxed cardboard, low friction
    "bag": (120.0, (0.03, 0.15), (0.4, 0.003, 0.0), 4),  # foil snack / coffee bags
    "fruit": (850.0, (0.1, 0.25), (0.4, 0.003, 1.5e-3), 6),  # waxy skin; rolling ~ lumpy shape
}
N_TRAIN_PER_CATEGORY = 14
N_UNSEEN_PER_CATEGORY = 9
N_UNSEEN_NOVEL_SHAPE = 5  # of the unseen objects per category, how many use unseen-only shapes


def _jitter(key: str) -> np.random.Generator:
    # Stable across runs and Python versions (unlike hash()).
    return np.random.default_rng([REGISTRY_SEED, zlib.crc32(key.encode())])


def _parts(kind: str, dims: np.ndarray) -> tuple[Part, ...]:
    x, y, z = (float(v) for v in dims)
    if kind in ("box", "cube"):
        return (Part("body", "box", (x / 2, y / 2, z / 2)),)
    if kind == "can":
        return (Part("body", "cylinder", (x / 2, z / 2, 0.0)),)
    if kind == "bottle":
        # Body, tapered into a neck and a slightly wider cap; the body alone makes it roll.
        r = x / 2
        body_h, cap_h = 0.72 * z, 0.016
        neck_h = z - body_h - cap_h
        neck_r = max(0.011, 0.38 * r)
        z0 = -z / 2
        return (
            Part("body", "cylinder", (r, body_h / 2, 0.0), (0.0, 0.0, z0 + body_h / 2)),
            Part(
                "neck", "cylinder", (neck_r, neck_h / 2, 0.0), (0.0, 0.0, z0 + body_h + neck_h / 2)
            ),
            Part(
                "cap", "cylinder", (neck_r + 0.002, cap_h / 2, 0.0), (0.0, 0.0, z / 2 - cap_h / 2)
            ),
        )
    if kind == "fruit":
        if np.ptp(dims) < 1e-9:
            return (Part("body", "sphere", (x / 2, 0.0, 0.0)),)
        return (Part("body", "ellipsoid", (x / 2, y / 2, z / 2)),)
    return ()


def _shell(kind: str, dims: np.ndarray) -> Shell:
    # Edges of at most ~4 cm: a 3 x 3 x 4 (34 vertices) or 3 x 3 x 5 (42 vertices) grid. The wall
    # is soft; the contents' radial springs set the grip stiffness and yield (measured in
    # tests/sim/test_objects.py: dents under a normal grip, crushed for good past ~2x of it).
    count = (3, 3, 4 if dims[2] <= 0.12 else 5)
    n_verts = math.prod(count) - math.prod(c - 2 for c in count)
    per_vertex = 34 / n_verts  # the contents' total stiffness does not depend on the mesh
    if kind == "carton":
        return Shell(count, 1e5, 0.001, 0.3, 0.002, 200.0 * per_vertex, 0.004, 0.3)
    return Shell(count, 1e5, 0.001, 0.3, 0.002, 100.0 * per_vertex, 0.008, 0.2)


def _make(shape: _Shape, colour: str, split: str) -> ObjectSpec:
    key = f"{shape.id}_{colour}"
    rng = _jitter(key)
    # A uniform scale keeps proportions; nothing grows past MAX_HEIGHT (hand room under a ceiling).
    dims = np.asarray(shape.dims) * min(rng.uniform(0.96, 1.04), MAX_HEIGHT / shape.dims[2])
    rgb = np.clip(np.asarray(COLOURS[colour]) + rng.uniform(-0.03, 0.03, 3), 0.0, 1.0)
    density, (m_lo, m_hi), friction, condim = _PHYSICS[shape.kind]
    parts = _parts(shape.kind, dims)
    volume = sum(p.volume for p in parts) if parts else float(np.prod(dims))
    mass = float(np.clip(density * volume * rng.uniform(0.9, 1.1), m_lo, m_hi))
    f_slide = friction[0] * rng.uniform(0.95, 1.05)
    return ObjectSpec(
        key=key,
        name=shape.name.format(c=colour),
        category=_CATEGORY_OF_KIND[shape.kind],
        kind=shape.kind,
        split=split,
        shape=shape.id,
        colour=colour,
        extents=tuple(round(float(v), 5) for v in dims),
        rgba=(*(round(float(v), 4) for v in rgb), 1.0),
        mass=round(mass, 4),
        friction=(round(float(f_slide), 4), friction[1], friction[2]),
        condim=condim,
        parts=parts,
        shell=_shell(shape.kind, dims) if _CATEGORY_OF_KIND[shape.kind] == "deformable" else None,
    )


def _build_registry() -> tuple[ObjectSpec, ...]:
    out: list[ObjectSpec] = []
    for ci, category in enumerate(CATEGORIES):
        shapes = [s for s in _SHAPES if _CATEGORY_OF_KIND[s.kind] == category]
        rng = np.random.default_rng([REGISTRY_SEED, ci])
        novel = [(s, c) for s in shapes if s.unseen_only for c in s.colours]
        shared = [(s, c) for s in shapes if not s.unseen_only for c in s.colours]
        novel = [novel[i] for i in rng.permutation(len(novel))]
        shared = [shared[i] for i in rng.permutation(len(shared))]
        n_novel = min(N_UNSEEN_NOVEL_SHAPE, len(novel))
        n_shared_unseen = N_UNSEEN_PER_CATEGORY - n_novel
        unseen = novel[:n_novel] + shared[:n_shared_unseen]
        train = shared[n_shared_unseen : n_shared_unseen + N_TRAIN_PER_CATEGORY]
        out += [_make(s, c, "train") for s, c in train]
        out += [_make(s, c, "unseen") for s, c in unseen]
    return tuple(sorted(out, key=lambda o: (SPLITS.index(o.split), o.category, o.key)))


REGISTRY: tuple[ObjectSpec, ...] = _build_registry()
_BY_KEY: dict[str, ObjectSpec] = {o.key: o for o in REGISTRY}


def get_object(key: str) -> ObjectSpec:
    if key not in _BY_KEY:
        raise InputError(f"unknown object {key!r}; expected one of {sorted(_BY_KEY)}")
    return _BY_KEY[key]


def objects_for(split: str, category: str | None = None) -> tuple[ObjectSpec, ...]:
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    if category is not None and category not in CATEGORIES:
        raise InputError(f"unknown category {category!r}; expected one of {list(CATEGORIES)}")
    return tuple(o for o in REGISTRY if o.split == split and category in (None, o.category))


# The last word of a shape's name is what the object is (box, can, apple): a VLM that names an
# object knows this much, so the controller may be told the category that word implies.
_CATEGORY_OF_WORD = {s.name.split()[-1]: _CATEGORY_OF_KIND[s.kind] for s in _SHAPES}


def category_of_name(name: str) -> str:
    """The category an object name implies ("red soda can" -> "cylinder"), by its last word
    that names a kind of object; plurals and a trailing number are tolerated."""
    for word in reversed(name.lower().split()):
        for w in (word, word[:-1] if word.endswith("s") else word):
            if w in _CATEGORY_OF_WORD:
                return _CATEGORY_OF_WORD[w]
    raise InputError(
        f"object name {name!r} names no known kind; expected a word among "
        f"{sorted(_CATEGORY_OF_WORD)}"
    )


# -- MuJoCo builders --------------------------------------------------------------------------

_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
}


def yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def object_needs_discrete_integrator(obj: ObjectSpec) -> bool:
    """Flex elasticity is rejected by implicit/implicitfast in MuJoCo 4: such scenes need
    ``mjINT_DISCRETE``, which also rejects noslip (use ``SimConfig.flex_impratio`` instead)."""
    return obj.deformable


def add_object(
    spec: mujoco.MjSpec,
    obj: ObjectSpec,
    body_name: str,
    pos: Sequence[float],
    yaw: float = 0.0,
) -> None:
    """Add ``obj`` as a free body ``body_name`` whose origin, the centre of the upright bounding
    box, is at ``pos`` (so it rests on a board at ``z = board_top + extents[2] / 2``)."""
    if obj.shell is not None:
        _add_shell(spec, obj, body_name, pos, yaw)
        return
    body = spec.worldbody.add_body(name=body_name, pos=list(pos), quat=yaw_quat(yaw))
    body.add_freejoint(name=f"{body_name}/joint")
    total = sum(p.volume for p in obj.parts)
    for p in obj.parts:
        body.add_geom(
            name=f"{body_name}/{p.name}",
            type=_GEOM_TYPES[p.type],
            size=list(p.size),
            pos=list(p.pos),
            mass=obj.mass * p.volume / total,
            rgba=list(obj.rgba),
            friction=list(obj.friction),
            condim=obj.condim,
            priority=OBJECT_PRIORITY,
        )


def object_qpos_address(model: mujoco.MjModel, body_name: str) -> int:
    """Start of the object's 7 pose numbers (x, y, z, qw, qx, qy, qz) in ``qpos`` (its 6
    velocities start at the same joint's ``jnt_dofadr``). Rigid objects: the free joint, world
    pose. Deformables: the holder's x slide; x, y, z are world coordinates but the quaternion is
    relative to the placement yaw, so read world orientation from ``data.xquat``."""
    for name in (f"{body_name}/x", f"{body_name}/joint"):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j >= 0:
            return int(model.jnt_qposadr[j])
    raise InputError(f"no object body {body_name!r} in the model")


def shell_mesh(count: Sequence[int], extents: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) centred on the origin and outward-wound triangles (m, 3) of the surface
    of an ``count``-vertex grid box."""
    nx, ny, nz = count
    grid = list(itertools.product(range(nx), range(ny), range(nz)))
    on_surface = [
        g for g in grid if g[0] in (0, nx - 1) or g[1] in (0, ny - 1) or g[2] in (0, nz - 1)
    ]
    index = {g: i for i, g in enumerate(on_surface)}
    scale = np.asarray(extents) / (np.asarray(count) - 1)
    verts = np.asarray(on_surface, float) * scale - np.asarray(extents) / 2
    tris: list[tuple[int, int, int]] = []
    n = (nx, ny, nz)
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for side in (0, n[axis] - 1):
            for i in range(n[u] - 1):
                for j in range(n[v] - 1):
                    quad = []
                    for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        g = [0, 0, 0]
                        g[axis], g[u], g[v] = side, i + di, j + dj
                        quad.append(index[tuple(g)])
                    a, b, c, d = quad
                    # (u, v, axis) is right-handed for axis 0 and 2; flip for axis 1 and the low side.
                    flip = (side == 0) != (axis == 1)
                    if flip:
                        tris += [(a, c, b), (a, d, c)]
                    else:
                        tris += [(a, b, c), (a, c, d)]
    return verts, np.asarray(tris, dtype=int)


def _add_shell(
    spec: mujoco.MjSpec, obj: ObjectSpec, body_name: str, pos: Sequence[float], yaw: float
) -> None:
    shell = obj.shell
    assert shell is not None
    # MuJoCo 4.0.1 gives a flex whose vertices hang off a *free* body placed away from the world
    # origin a spurious contact torque (it spins on its own). Splitting the free joint into
    # three slides on a holder body and a ball joint on a child at the holder's origin avoids
    # it; qpos/qvel keep a free joint's 7/6 layout (x, y, z, quaternion), with x, y, z in world
    # coordinates and the quaternion relative to the placement yaw (identity at placement).
    holder = spec.worldbody.add_body(name=f"{body_name}/base", pos=list(pos))
    for axis, name, p in zip(np.eye(3), "xyz", pos, strict=True):
        # ref = placement: these qpos values are world coordinates, as a free joint's are.
        holder.add_joint(
            name=f"{body_name}/{name}",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=axis.tolist(),
            ref=float(p),
        )
    holder.explicitinertial = True
    holder.mass = 1e-3
    holder.inertia = [1e-8] * 3
    body = holder.add_body(name=body_name, quat=yaw_quat(yaw))
    body.add_joint(name=f"{body_name}/joint", type=mujoco.mjtJoint.mjJNT_BALL)
    # Vertices sit one flex radius inside the extents, so the collision surface matches them.
    verts, tris = shell_mesh(shell.count, np.asarray(obj.extents) - 2 * SHELL_RADIUS)
    core_mass = obj.mass * shell.core_fraction
    vert_mass = obj.mass * (1 - shell.core_fraction) / len(verts)
    # The root carries part of the mass (contents) at the centre; it has no geom of its own.
    body.explicitinertial = True
    body.mass = core_mass
    r = min(obj.extents) / 2
    body.inertia = [0.4 * core_mass * r * r] * 3
    names = []
    for i, v in enumerate(verts):
        vb = body.add_body(name=f"{body_name}/v{i}", pos=v.tolist())
        vb.explicitinertial = True
        vb.mass = vert_mass
        vb.inertia = [1e-7] * 3
        vb.add_joint(
            name=f"{body_name}/v{i}/radial",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=(v / np.linalg.norm(v)).tolist(),
            stiffness=shell.content_stiffness,
            springyield=shell.content_yield,
            # A vertex may not pass the centre: the shell can flatten but not turn inside out.
            limited=True,
            range=[-0.8 * float(np.linalg.norm(v)), 0.5 * float(np.linalg.norm(v))],
        )
        names.append(vb.name)
    spec.add_flex(
        name=f"{body_name}/flex",
        dim=2,
        vertbody=names,
        vert=[0.0] * (3 * len(verts)),
        elem=tris.ravel().tolist(),
        radius=SHELL_RADIUS,
        young=shell.young,
        poisson=shell.poisson,
        thickness=shell.thickness,
        damping=shell.damping,
        elastic2d=3,  # membrane + bending
        rgba=list(obj.rgba),
        friction=list(obj.friction),
        condim=obj.condim,
        priority=OBJECT_PRIORITY,
        selfcollide=mujoco.mjtFlexSelf.mjFLEXSELF_NONE,
    )


def _shell_volume(points: np.ndarray, tris: np.ndarray) -> float:
    a, b, c = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def deformation(model: mujoco.MjModel, data: mujoco.MjData, body_name: str) -> float:
    """Relative volume lost by a deformable's shell: 0 at rest, 0.25 = a quarter squeezed out.
    Rigid objects always return 0."""
    flex_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, f"{body_name}/flex")
    if flex_id < 0:
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name) < 0:
            raise InputError(f"no object body {body_name!r} in the model")
        return 0.0
    adr, num = model.flex_vertadr[flex_id], model.flex_vertnum[flex_id]
    start, n_elem = model.flex_elemdataadr[flex_id], model.flex_elemnum[flex_id]
    tris = model.flex_elem[start : start + 3 * n_elem].reshape(-1, 3)
    now = data.flexvert_xpos[adr : adr + num]
    # Rest shape: vertex bodies' offsets from the root (each vertex sits at its body origin).
    rest = model.body_pos[model.flex_vertbodyid[adr : adr + num]]
    v0 = _shell_volume(rest, tris)
    return max(0.0, 1.0 - _shell_volume(now, tris) / v0)


def object_segmentation_ids(model: mujoco.MjModel, body_name: str) -> set[tuple[int, int]]:
    """(objtype, objid) pairs the segmentation renderer reports for this object's pixels."""
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if body_id < 0:
        raise InputError(f"no object body {body_name!r} in the model")
    ids = {
        (int(mujoco.mjtObj.mjOBJ_GEOM), g)
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body_id
    }
    flex_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, f"{body_name}/flex")
    if flex_id >= 0:
        ids.add((int(mujoco.mjtObj.mjOBJ_FLEX), flex_id))
    return ids
