"""Three-layer shelf variants built from box primitives in a MuJoCo ``MjSpec``.

Every variant keeps the paper's geometry fixed (board tops at 0.30 / 0.55 / 0.80 m, 0.25 m
spacing, 0.40 m depth) and varies what a policy must generalise over: width, board thickness
(which sets the clearance under each ceiling), a front lip, a centre divider and the finish.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco

from spacedex.errors import InputError

BOARD_TOPS: tuple[float, float, float] = (0.30, 0.55, 0.80)
LAYER_SPACING = 0.25
DEPTH = 0.40
TOP_BOARD_Z = BOARD_TOPS[-1] + LAYER_SPACING  # top surface of the board closing layer 3
BACK_THICKNESS = 0.012
LEG_SIZE = 0.04
LIP_THICKNESS = 0.012
DIVIDER_THICKNESS = 0.016
SHELF_BODY = "shelf"
GEOM_PREFIX = "shelf/"


@dataclasses.dataclass(frozen=True)
class ShelfVariant:
    name: str
    split: str  # "train" or "unseen"
    width: float  # outer width along y, walls included
    board_thickness: float  # boards grow downward from the fixed top surfaces
    wall_thickness: float
    lip_height: float  # 0 means no front lip
    divider: bool  # full-height centre divider on every layer
    rgba: tuple[float, float, float, float]
    friction: float  # sliding friction of the shelf surfaces

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


SHELF_VARIANTS: dict[str, ShelfVariant] = {
    v.name: v
    for v in (
        ShelfVariant(
            "oak_plain", "train", 0.80, 0.018, 0.018, 0.0, False, (0.62, 0.47, 0.32, 1), 0.5
        ),
        ShelfVariant(
            "steel_lipped", "train", 0.90, 0.025, 0.020, 0.020, False, (0.55, 0.58, 0.62, 1), 0.4
        ),
        ShelfVariant(
            "walnut_divided", "train", 0.84, 0.022, 0.018, 0.0, True, (0.40, 0.28, 0.20, 1), 0.5
        ),
        # Held out: narrowest, thickest boards (least clearance), lip and divider together.
        ShelfVariant(
            "graphite_compact",
            "unseen",
            0.72,
            0.030,
            0.022,
            0.015,
            True,
            (0.30, 0.31, 0.33, 1),
            0.45,
        ),
    )
}


def get_variant(name: str) -> ShelfVariant:
    if name not in SHELF_VARIANTS:
        raise InputError(
            f"unknown shelf variant {name!r}; expected one of {sorted(SHELF_VARIANTS)}"
        )
    return SHELF_VARIANTS[name]


def variants_for(split: str) -> tuple[ShelfVariant, ...]:
    from spacedex.sim.config import SPLITS

    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {list(SPLITS)}")
    return tuple(v for v in SHELF_VARIANTS.values() if v.split == split)


@dataclasses.dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle in the world xy-plane."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def contains(self, x: float, y: float, half_x: float = 0.0, half_y: float = 0.0) -> bool:
        return (
            self.x_min + half_x <= x <= self.x_max - half_x
            and self.y_min + half_y <= y <= self.y_max - half_y
        )

    def to_dict(self) -> dict[str, float]:
        return {k: round(v, 6) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class LayerLayout:
    index: int  # 1 (bottom) .. 3 (top)
    board_top_z: float
    ceiling_bottom_z: float
    interior: Rect  # free of side walls, back panel and lip (may contain the divider)
    compartments: tuple[Rect, ...]  # free of the divider too; (interior,) without one

    @property
    def clearance(self) -> float:
        return self.ceiling_bottom_z - self.board_top_z

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "board_top_z": round(self.board_top_z, 6),
            "ceiling_bottom_z": round(self.ceiling_bottom_z, 6),
            "clearance": round(self.clearance, 6),
            "interior": self.interior.to_dict(),
            "compartments": [c.to_dict() for c in self.compartments],
        }


@dataclasses.dataclass(frozen=True)
class ShelfLayout:
    variant: str
    split: str
    front_x: float
    back_x: float  # outer back face
    width: float
    depth: float
    layers: tuple[LayerLayout, ...]

    def layer(self, index: int) -> LayerLayout:
        if index not in (1, 2, 3):
            raise InputError(f"layer={index!r} is not valid; expected one of [1, 2, 3]")
        return self.layers[index - 1]

    def to_dict(self) -> dict[str, Any]:
        return {
            "variant": self.variant,
            "split": self.split,
            "front_x": round(self.front_x, 6),
            "back_x": round(self.back_x, 6),
            "width": round(self.width, 6),
            "depth": round(self.depth, 6),
            "layers": [layer.to_dict() for layer in self.layers],
        }


def shelf_layout(variant: ShelfVariant, front_x: float) -> ShelfLayout:
    """The layout of ``variant`` without building anything (pure geometry)."""
    t = variant.board_thickness
    inner_y = variant.width / 2 - variant.wall_thickness
    x_min = front_x + (LIP_THICKNESS if variant.lip_height > 0 else 0.0)
    x_max = front_x + DEPTH - BACK_THICKNESS
    layers = []
    for i, top in enumerate(BOARD_TOPS, start=1):
        interior = Rect(x_min, x_max, -inner_y, inner_y)
        if variant.divider:
            half = DIVIDER_THICKNESS / 2
            comps = (Rect(x_min, x_max, -inner_y, -half), Rect(x_min, x_max, half, inner_y))
        else:
            comps = (interior,)
        layers.append(LayerLayout(i, top, top + LAYER_SPACING - t, interior, comps))
    return ShelfLayout(
        variant.name, variant.split, front_x, front_x + DEPTH, variant.width, DEPTH, tuple(layers)
    )


def add_shelf(spec: mujoco.MjSpec, variant: ShelfVariant, front_x: float) -> ShelfLayout:
    """Add ``variant`` as a static body ``shelf`` whose open front is at ``x = front_x``."""
    if isinstance(variant, str):
        variant = get_variant(variant)
    layout = shelf_layout(variant, front_x)
    body = spec.worldbody.add_body(name=SHELF_BODY)
    t, wt, w = variant.board_thickness, variant.wall_thickness, variant.width
    inner_y = w / 2 - wt
    x0, x1 = front_x, front_x + DEPTH
    bottom = BOARD_TOPS[0] - t  # underside of the lowest board: legs stop here

    def box(name: str, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> None:
        body.add_geom(
            name=GEOM_PREFIX + name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[(a + b) / 2 for a, b in zip(lo, hi, strict=True)],
            size=[(b - a) / 2 for a, b in zip(lo, hi, strict=True)],
            rgba=list(variant.rgba),
            friction=[variant.friction, 0.005, 0.0001],
            contype=1,
            conaffinity=1,
            condim=3,
        )

    for i, top in enumerate(BOARD_TOPS, start=1):
        box(f"board{i}", (x0, -inner_y, top - t), (x1 - BACK_THICKNESS, inner_y, top))
    box("top", (x0, -w / 2, TOP_BOARD_Z - t), (x1, w / 2, TOP_BOARD_Z))
    box("wall_left", (x0, inner_y, bottom), (x1, w / 2, TOP_BOARD_Z - t))
    box("wall_right", (x0, -w / 2, bottom), (x1, -inner_y, TOP_BOARD_Z - t))
    box("back", (x1 - BACK_THICKNESS, -inner_y, bottom), (x1, inner_y, TOP_BOARD_Z - t))
    # Legs under the corners carry the frame to the ground.
    for name, (lx, ly) in {
        "leg_fl": (x0, -w / 2),
        "leg_fr": (x0, w / 2 - LEG_SIZE),
        "leg_bl": (x1 - LEG_SIZE, -w / 2),
        "leg_br": (x1 - LEG_SIZE, w / 2 - LEG_SIZE),
    }.items():
        box(name, (lx, ly, 0.0), (lx + LEG_SIZE, ly + LEG_SIZE, bottom))
    for layer in layout.layers:
        i, top = layer.index, layer.board_top_z
        if variant.lip_height > 0:
            box(
                f"lip{i}",
                (x0, -inner_y, top),
                (x0 + LIP_THICKNESS, inner_y, top + variant.lip_height),
            )
        if variant.divider:
            half = DIVIDER_THICKNESS / 2
            box(
                f"divider{i}", (x0, -half, top), (x1 - BACK_THICKNESS, half, layer.ceiling_bottom_z)
            )
    return layout
