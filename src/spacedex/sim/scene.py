"""Scene sampling: a shelf variant, a target on one layer, distractors that may block it.

Pure data and deterministic from the seed: :func:`sample_scene` returns a :class:`SceneSpec`
recording the ground truth (placements and who blocks the target, and how), and
:func:`build_scene` turns it into MuJoCo bodies. Footprints are checked as yaw-rotated
bounding rectangles with a gap, so no two objects start interpenetrating.

Balance: seeds are dealt in blocks of 12, each block a fixed-seed permutation of all
(layer, category) pairs, so layers and categories are balanced over any 12 consecutive seeds.
Whether the target is blocked follows a golden-ratio sequence over seeds, so the blocked share
matches ``SimConfig.occluded_fraction`` over any long run of seeds.

Shelf variants: the train split uses the three train variants; the unseen split uses the
held-out variant in half of the scenes and a train variant in the other half (new objects are
then tested both on a known and on a new shelf).
"""

from __future__ import annotations

import colorsys
import dataclasses
import itertools
import math
from typing import Any

import mujoco
import numpy as np

from spacedex.errors import InputError
from spacedex.sim.config import CATEGORIES, SPLITS, SimConfig
from spacedex.sim.objects import ObjectSpec, add_object, get_object, objects_for
from spacedex.sim.robot import BASE_HEIGHT, WRIST_TO_SITE
from spacedex.sim.shelf import (
    SHELF_VARIANTS,
    Rect,
    ShelfLayout,
    add_shelf,
    get_variant,
    shelf_layout,
    variants_for,
)

RELATIONS = ("in_front_of", "beside", "on_top_of")
SCENE_SEED = 7_2025
PAINT_SEED = 3_1415
GAP = 0.006  # minimum free gap between footprints (m)
WALL_MARGIN = 0.01  # keep clear of side walls, divider and back panel
FRONT_MARGIN = 0.03  # keep objects off the very front edge of the board
HAND_ROOM = 0.03  # free height left above any object, under the ceiling
# Free height above a stacked blocker: the hand reaches ~3 cm above its grasp point and the
# success lift is 4 cm (with 5-6 cm the expert lifted stacks only 2 cm: train seeds 31, 60, 80).
STACK_ROOM = 0.08
# The (right) hand enters through the front and closes on one side of the target: the -y side
# with the thumb up, or, for targets too short for the upright palm, the +y side with the thumb
# down (``grasp_side``). The target keeps a free lane on that side, from the shelf front to its
# far end, and stays within the arm's reach.
TARGET_HAND_ROOM = 0.085  # m free between the target's grasp side and a wall or the divider
THUMB_ROOM = 0.045  # m to a wall on the far side: the open thumb reaches past a slim target
HAND_LANE = 0.07  # m: width of the lane the hand travels in beside the target
LOW_TARGET_HEIGHT = 0.068  # m: targets lower than this are grasped thumb-down from +y
TARGET_MAX_DEPTH = 0.22  # m from the shelf front to the target centre
# The arm's wrist reaches 0.54 m from the shoulder: targets are kept where a grasp needs at most
# TARGET_MAX_REACH, so corners of the outer layers hold distractors only.
TARGET_MAX_REACH = 0.50
BESIDE_GAP = (0.008, 0.02)  # a "tight" side gap: no finger fits between
FRONT_GAP = (0.008, 0.03)
_GOLDEN = (math.sqrt(5) - 1) / 2


@dataclasses.dataclass(frozen=True)
class PlacedObject:
    body: str  # "obj0" is the target, "obj1".. the distractors
    key: str
    name: str
    category: str
    layer: int
    position: tuple[float, float, float]  # body origin = centre of the upright bounding box
    yaw: float  # rad about +z
    extents: tuple[float, float, float]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    seed: int
    split: str
    shelf_variant: str
    target: str  # object key of the target
    objects: tuple[PlacedObject, ...]  # objects[0] is the target
    blockers: tuple[tuple[str, str, str], ...]  # (blocker body, relation, direction)

    @property
    def target_object(self) -> PlacedObject:
        return self.objects[0]

    @property
    def layer(self) -> int:
        return self.objects[0].layer

    @property
    def category(self) -> str:
        return self.objects[0].category

    @property
    def subtasks(self) -> tuple[str, ...]:
        """Bodies to grasp in dependency order, by ground truth: what sits on the target first,
        then the other blockers, the target last."""
        rank = {"on_top_of": 0, "in_front_of": 1, "beside": 2}
        ordered = sorted(self.blockers, key=lambda b: rank[b[1]])
        return (*dict.fromkeys(b[0] for b in ordered), self.objects[0].body)

    @property
    def needs_discrete_integrator(self) -> bool:
        return any(get_object(o.key).deformable for o in self.objects)

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "split": self.split,
            "shelf_variant": self.shelf_variant,
            "target": self.target,
            "objects": [o.to_dict() for o in self.objects],
            "blockers": [list(b) for b in self.blockers],
        }


# -- geometry helpers -------------------------------------------------------------------------


def _half_footprint(obj: ObjectSpec, yaw: float) -> tuple[float, float]:
    """Half sizes along world x, y of the yaw-rotated footprint (round ones ignore yaw)."""
    hx, hy = obj.extents[0] / 2, obj.extents[1] / 2
    if obj.category in ("cylinder",) or (obj.category == "spherical" and abs(hx - hy) < 1e-9):
        return hx, hy
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return c * hx + s * hy, s * hx + c * hy


@dataclasses.dataclass(frozen=True)
class _Foot:
    x: float
    y: float
    hx: float
    hy: float
    z0: float  # bottom
    z1: float  # top
    side: int = -1  # a target's grasp side (``grasp_side``)

    def overlaps(self, other: _Foot, gap: float = GAP) -> bool:
        return (
            abs(self.x - other.x) < self.hx + other.hx + gap
            and abs(self.y - other.y) < self.hy + other.hy + gap
            and self.z0 < other.z1
            and other.z0 < self.z1
        )


def grasp_side(category: str, height: float) -> int:
    """The side of the target the hand closes on: -1 (its -y side, thumb up) or +1 (+y, thumb
    down, for fruit and for targets too short for the upright palm)."""
    return 1 if category == "spherical" or height < LOW_TARGET_HEIGHT else -1


def _hand_lane(target: _Foot, front_x: float) -> _Foot:
    """Where the hand travels to reach ``target``: beside it on its grasp side, from the front."""
    side = target.side
    y = target.y + side * (target.hy + HAND_LANE / 2)
    x0, x1 = front_x, target.x + target.hx
    return _Foot((x0 + x1) / 2, y, (x1 - x0) / 2, HAND_LANE / 2, target.z0, target.z1)


def _relation(target: _Foot, other: _Foot) -> tuple[str, str] | None:
    """How ``other`` blocks ``target`` (same layer), if it does. Beside counts only on the
    target's grasp side, where it is in the hand's way."""
    y_overlap = min(target.y + target.hy, other.y + other.hy) - max(
        target.y - target.hy, other.y - other.hy
    )
    x_overlap = min(target.x + target.hx, other.x + other.hx) - max(
        target.x - target.hx, other.x - other.hx
    )
    if other.z0 >= target.z1 - 1e-6 and x_overlap > 0 and y_overlap > 0:
        return "on_top_of", "above"
    if other.z0 >= target.z1 - 1e-6:
        return None
    front_gap = (target.x - target.hx) - (other.x + other.hx)
    if 0 <= front_gap <= FRONT_GAP[1] + 1e-6 and y_overlap > 0.25 * 2 * target.hy:
        return "in_front_of", "front"
    side = target.side
    if x_overlap > 0 and (other.y - target.y) * side > 0:
        side_gap = abs(other.y - target.y) - target.hy - other.hy
        if 0 <= side_gap < HAND_LANE:
            return "beside", "left" if other.y > target.y else "right"
    return None


# The hand's clearance on either side of the target in its approach region: its lane's width,
# so a ``beside`` blocker (closer than HAND_LANE on the grasp side) starts inside the region.
APPROACH_CLEARANCE = HAND_LANE


def approach_region(
    scene: SceneSpec, shelf: ShelfLayout, clearance: float = APPROACH_CLEARANCE
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The target's approach region: the world-frame box ``(lo, hi)`` the hand passes through
    from the shelf's open face to the target, as the scene placed it.

    x runs from the open face (``shelf.front_x``) to the target's far side, y over the target's
    yaw-rotated footprint widened by ``clearance`` on both sides, z over its layer, from the
    board top to the underside of the board above. Every blocker of the scene starts inside it
    (``in_front_of``: between the face and the target; ``beside``: within ``HAND_LANE`` of its
    side; ``on_top_of``: above it, under the ceiling). Evaluator-side truth (the env's
    ``info["blockers_cleared"]``), never an input to control.
    """
    t = scene.target_object
    hx, hy = _half_footprint(get_object(t.key), t.yaw)
    layer = shelf.layer(t.layer)
    x, y = t.position[0], t.position[1]
    lo = (shelf.front_x, y - hy - clearance, layer.board_top_z)
    hi = (x + hx, y + hy + clearance, layer.ceiling_bottom_z)
    return lo, hi


# -- sampling ---------------------------------------------------------------------------------


def _validate(
    split: str,
    layer: int | None,
    category: str | None,
    target: str | None,
    shelf_variant: str | None,
) -> ObjectSpec | None:
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    if layer is not None and layer not in (1, 2, 3):
        raise InputError(f"layer={layer!r} is not valid; expected one of [1, 2, 3]")
    if category is not None and category not in CATEGORIES:
        raise InputError(f"unknown category {category!r}; expected one of {list(CATEGORIES)}")
    if shelf_variant is not None and shelf_variant not in SHELF_VARIANTS:
        raise InputError(
            f"unknown shelf variant {shelf_variant!r}; expected one of {sorted(SHELF_VARIANTS)}"
        )
    if target is None:
        return None
    obj = get_object(target)
    if obj.split != split:
        valid = sorted(o.key for o in objects_for(split, category))
        raise InputError(
            f"target {target!r} is a {obj.split} object, not in split {split!r}; expected one of {valid}"
        )
    if category is not None and obj.category != category:
        valid = sorted(o.key for o in objects_for(split, category))
        raise InputError(
            f"target {target!r} is a {obj.category}, not a {category}; expected one of {valid}"
        )
    return obj


def _balanced_cell(seed: int) -> tuple[int, str]:
    cells = list(itertools.product((1, 2, 3), CATEGORIES))
    block, offset = divmod(seed, len(cells))
    order = np.random.default_rng([SCENE_SEED, 1, block]).permutation(len(cells))
    return cells[order[offset]]


def is_blocked_seed(seed: int, occluded_fraction: float) -> bool:
    return (seed * _GOLDEN) % 1.0 < occluded_fraction


def _pick_variant(seed: int, split: str) -> str:
    # Whole 12-seed blocks share a variant, so variants are balanced too and independent of
    # the (layer, category) cell.
    if split == "unseen" and seed % 2 == 0:
        return variants_for("unseen")[0].name
    train = variants_for("train")
    return train[(seed // 12) % len(train)].name


class _Pool:
    """Distractor candidates in sampled order; caps the number of (slow) deformables."""

    def __init__(self, objects: list[ObjectSpec], n_deformable: int, max_deformable: int) -> None:
        self.objects = objects
        self.n_deformable = n_deformable
        self.max_deformable = max_deformable

    def peek(self, ok: Any, skip: int = 0) -> ObjectSpec | None:
        found = [
            o
            for o in self.objects
            if ok(o) and (not o.deformable or self.n_deformable < self.max_deformable)
        ]
        return found[skip] if skip < len(found) else None

    def take(self, obj: ObjectSpec) -> None:
        self.objects.remove(obj)
        self.n_deformable += int(obj.deformable)


class _Placer:
    """Rejection sampling of footprints inside a layer's compartments."""

    def __init__(self, layout: ShelfLayout, rng: np.random.Generator, shoulder: np.ndarray) -> None:
        self.layout = layout
        self.rng = rng
        self.shoulder = shoulder
        self.feet: dict[int, list[_Foot]] = {1: [], 2: [], 3: []}
        self.keep_out: dict[int, list[_Foot]] = {1: [], 2: [], 3: []}  # the hand's lane

    @staticmethod
    def region(comp: Rect, hx: float, hy: float) -> tuple[float, float, float, float]:
        """Where a footprint's centre may go in ``comp`` (x0, x1, y0, y1)."""
        return (
            comp.x_min + FRONT_MARGIN + hx,
            comp.x_max - WALL_MARGIN - hx,
            comp.y_min + WALL_MARGIN + hy,
            comp.y_max - WALL_MARGIN - hy,
        )

    def fits(self, layer: int, foot: _Foot, *, in_lane: bool = False) -> bool:
        lay = self.layout.layer(layer)
        if foot.z1 > lay.ceiling_bottom_z - HAND_ROOM + 1e-9:
            return False
        inside = any(
            c.x_min + FRONT_MARGIN - 1e-9 <= foot.x - foot.hx
            and foot.x + foot.hx <= c.x_max - WALL_MARGIN + 1e-9
            and c.y_min + WALL_MARGIN - 1e-9 <= foot.y - foot.hy
            and foot.y + foot.hy <= c.y_max - WALL_MARGIN + 1e-9
            for c in lay.compartments
        )
        lanes = [] if in_lane else self.keep_out[layer]
        return inside and not any(foot.overlaps(f) for f in (*self.feet[layer], *lanes))

    def random(
        self, layer: int, obj: ObjectSpec, yaw: float, tries: int = 60, *, target: bool = False
    ) -> _Foot | None:
        lay = self.layout.layer(layer)
        hx, hy = _half_footprint(obj, yaw)
        z0 = lay.board_top_z
        for _ in range(tries):
            comp = lay.compartments[int(self.rng.integers(len(lay.compartments)))]
            x0, x1, y0, y1 = self.region(comp, hx, hy)
            if target:
                x1 = min(x1, self.layout.front_x + TARGET_MAX_DEPTH)
                if grasp_side(obj.category, obj.extents[2]) < 0:
                    y0 = max(y0, comp.y_min + TARGET_HAND_ROOM + hy)
                    y1 = min(y1, comp.y_max - THUMB_ROOM - hy)
                else:
                    y0 = max(y0, comp.y_min + THUMB_ROOM + hy)
                    y1 = min(y1, comp.y_max - TARGET_HAND_ROOM - hy)
            if x0 > x1 or y0 > y1:
                continue
            foot = _Foot(
                float(self.rng.uniform(x0, x1)),
                float(self.rng.uniform(y0, y1)),
                hx,
                hy,
                z0,
                z0 + obj.extents[2],
                grasp_side(obj.category, obj.extents[2]),
            )
            if self.fits(layer, foot) and (not target or self.reachable(foot)):
                return foot
        return None

    def has_hand_room(self, layer: int, foot: _Foot) -> bool:
        """Whether the hand can grasp ``foot`` (not yet placed) as a target: ``TARGET_HAND_ROOM``
        to the wall or divider on its grasp side, and its lane free of every placed object."""
        comp = next(
            (c for c in self.layout.layer(layer).compartments if c.y_min <= foot.y <= c.y_max),
            None,
        )
        if comp is None:
            return False
        room = comp.y_max - (foot.y + foot.hy) if foot.side > 0 else foot.y - foot.hy - comp.y_min
        lane = _hand_lane(foot, self.layout.front_x)
        free = not any(lane.overlaps(f) for f in self.feet[layer])
        return room >= TARGET_HAND_ROOM - 1e-9 and free

    def reachable(self, target: _Foot) -> bool:
        """Whether the arm's wrist can get to where a side grasp of ``target`` puts it."""
        site_z = max(target.z0 + 0.06, (target.z0 + target.z1) / 2)
        wrist = np.array([target.x + 0.015 - WRIST_TO_SITE, target.y, site_z])
        return float(np.linalg.norm(wrist - self.shoulder)) <= TARGET_MAX_REACH


def _shoulder(cfg: SimConfig) -> np.ndarray:
    return np.asarray(cfg.robot_base, float) + np.array([0.0, 0.0, BASE_HEIGHT])


def _yaw(rng: np.random.Generator) -> float:
    # Mostly facing the robot, with some variety; round objects' yaw only changes their texture.
    return float(rng.uniform(-0.35, 0.35))


def _blocker_foot(
    relation: str, target: _Foot, blocker: ObjectSpec, yaw: float, rng: np.random.Generator
) -> _Foot:
    hx, hy = _half_footprint(blocker, yaw)
    h = blocker.extents[2]
    side = grasp_side(blocker.category, h)
    if relation == "on_top_of":
        return _Foot(target.x, target.y, hx, hy, target.z1, target.z1 + h, side)
    if relation == "in_front_of":
        gap = float(rng.uniform(*FRONT_GAP))
        dy = float(rng.uniform(-0.4, 0.4)) * min(hy, target.hy)
        x = target.x - target.hx - gap - hx
        return _Foot(x, target.y + dy, hx, hy, target.z0, target.z0 + h, side)
    gap = float(rng.uniform(*BESIDE_GAP))
    dx = float(rng.uniform(-0.3, 0.3)) * min(hx, target.hx)
    y = target.y + target.side * (target.hy + gap + hy)  # in the hand's way
    return _Foot(target.x + dx, y, hx, hy, target.z0, target.z0 + h, side)


def sample_scene(
    seed: int,
    split: str = "train",
    *,
    layer: int | None = None,
    category: str | None = None,
    target: str | None = None,
    shelf_variant: str | None = None,
    cfg: SimConfig | None = None,
) -> SceneSpec:
    """Sample a scene deterministically from ``seed`` (fixed options override the sampler)."""
    cfg = cfg or SimConfig()
    target_obj = _validate(split, layer, category, target, shelf_variant)
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed={seed!r} must be a non-negative integer")
    seed = int(seed)
    rng = np.random.default_rng([SCENE_SEED, seed, SPLITS.index(split)])
    cell_layer, cell_category = _balanced_cell(seed)
    layer = layer or cell_layer
    if target_obj is not None:
        category = target_obj.category
    category = category or cell_category
    variant = shelf_variant or _pick_variant(seed, split)
    layout = shelf_layout(get_variant(variant), cfg.shelf_front_x)
    if target_obj is None:
        candidates = objects_for(split, category)
        target_obj = candidates[int(rng.integers(len(candidates)))]

    n_distractors = int(rng.integers(cfg.min_distractors, cfg.max_distractors + 1))
    others = [o for o in objects_for(split) if o.key != target_obj.key]
    order = [others[i] for i in rng.permutation(len(others))]
    want_block = n_distractors > 0 and is_blocked_seed(seed, cfg.occluded_fraction)

    attempts = 20
    for attempt in range(attempts):
        # A target spot can leave no room for a blocker: resample it, as a last resort unblocked.
        block = want_block and attempt < attempts - 1
        placer = _Placer(layout, rng, _shoulder(cfg))
        t_yaw = _yaw(rng)
        t_foot = placer.random(layer, target_obj, t_yaw, target=True)
        if t_foot is None:
            raise InputError(
                f"object {target_obj.key!r} does not fit on layer {layer} of shelf {variant!r}"
            )
        placer.feet[layer].append(t_foot)
        placer.keep_out[layer].append(_hand_lane(t_foot, layout.front_x))
        placed: list[tuple[ObjectSpec, int, _Foot, float]] = [(target_obj, layer, t_foot, t_yaw)]
        pool = _Pool(list(order), int(target_obj.deformable), cfg.max_deformables)
        if block and not _place_blocker(rng, placer, layer, t_foot, target_obj, pool, placed):
            continue
        while len(placed) - 1 < n_distractors:
            obj = pool.peek(lambda o: True)
            if obj is None:
                break
            pool.take(obj)
            on_layer = layer if rng.random() < 0.7 else int(rng.integers(1, 4))
            yaw = _yaw(rng)
            for lay_i in dict.fromkeys([on_layer, 1, 2, 3]):
                foot = placer.random(lay_i, obj, yaw)
                if foot is not None:
                    placer.feet[lay_i].append(foot)
                    placed.append((obj, lay_i, foot, yaw))
                    break
        break

    objects = tuple(
        PlacedObject(
            body=f"obj{i}",
            key=o.key,
            name=o.name,
            category=o.category,
            layer=lay_i,
            position=(round(f.x, 6), round(f.y, 6), round(f.z0 + o.extents[2] / 2, 6)),
            yaw=round(yaw, 6),
            extents=o.extents,
        )
        for i, (o, lay_i, f, yaw) in enumerate(placed)
    )
    blockers = tuple(
        (f"obj{i}", *rel)
        for i, (_o, lay_i, f, _y) in enumerate(placed[1:], start=1)
        if lay_i == layer and (rel := _relation(t_foot, f)) is not None
    )
    return SceneSpec(seed, split, variant, target_obj.key, objects, blockers)


def _place_blocker(
    rng: np.random.Generator,
    placer: _Placer,
    layer: int,
    t_foot: _Foot,
    target: ObjectSpec,
    pool: _Pool,
    placed: list[tuple[ObjectSpec, int, _Foot, float]],
) -> bool:
    relations = ["in_front_of", "beside"]
    room = placer.layout.layer(layer).ceiling_bottom_z - STACK_ROOM - t_foot.z1
    if target.stackable and room > 0.04:
        relations.append("on_top_of")
    order = [relations[i] for i in rng.permutation(len(relations))]
    if "on_top_of" in order and rng.random() < 0.5:
        # Stacks are only possible on cuboids: try them first more often to keep them common.
        order.remove("on_top_of")
        order.insert(0, "on_top_of")
    for relation in order:

        def ok(o: ObjectSpec, relation: str = relation) -> bool:
            if relation == "beside":
                # Grasped on its side away from the target: the side facing it has no lane.
                return grasp_side(o.category, o.extents[2]) == t_foot.side
            if relation != "on_top_of":
                return True
            # A flat-bottomed cuboid no larger than the target's top face: a stable stack.
            return (
                o.stackable
                and o.extents[0] <= target.extents[0] + 0.005
                and o.extents[1] <= target.extents[1] + 0.005
                and o.extents[2] <= room
            )

        for attempt in range(4):
            blocker = pool.peek(ok, attempt)
            if blocker is None:
                break
            yaw = placed[0][3] if relation == "on_top_of" else _yaw(rng)
            foot = _blocker_foot(relation, t_foot, blocker, yaw, rng)
            # A blocker may stand in the target's lane, but must itself be removable: within
            # reach, with its own hand room and lane (on top, the hand comes in above the target).
            removable = relation == "on_top_of" or (
                placer.has_hand_room(layer, foot) and placer.reachable(foot)
            )
            if removable and placer.fits(layer, foot, in_lane=True):
                pool.take(blocker)
                placer.feet[layer].append(foot)
                placed.append((blocker, layer, foot, yaw))
                if relation != "on_top_of":
                    placer.keep_out[layer].append(_hand_lane(foot, placer.layout.front_x))
                return True
    return False


def random_paint(seed: int) -> tuple[float, float, float, float]:
    """A shelf colour from ``seed`` alone (its own stream: the scene's draws are unchanged):
    any hue, saturation up to 0.7, value 0.15-0.85, from near-black to pale, grey to vivid."""
    rng = np.random.default_rng([PAINT_SEED, seed])
    h, s, v = rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.7), rng.uniform(0.15, 0.85)
    return (*colorsys.hsv_to_rgb(h, s, v), 1.0)


def build_scene(scene: SceneSpec, spec: mujoco.MjSpec, cfg: SimConfig | None = None) -> ShelfLayout:
    """Add the shelf and every object of ``scene`` to ``spec`` (robot and cameras come from
    others). Physics options are left to the caller: see ``scene.needs_discrete_integrator``."""
    cfg = cfg or SimConfig()
    variant = get_variant(scene.shelf_variant)
    if cfg.shelf_rgba is not None:
        variant = dataclasses.replace(variant, rgba=tuple(cfg.shelf_rgba))
    elif cfg.shelf_paint == "random" and scene.split == "train":
        variant = dataclasses.replace(variant, rgba=random_paint(scene.seed))
    layout = add_shelf(spec, variant, cfg.shelf_front_x)
    for o in scene.objects:
        add_object(spec, get_object(o.key), o.body, o.position, o.yaw)
    return layout
