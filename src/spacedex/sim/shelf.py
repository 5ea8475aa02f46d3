"""Three-layer shelf variants built from box primitives in a MuJoCo ``MjSpec``.

Every variant keeps the paper's geometry fixed (board tops at 0.30 / 0.55 / 0.80 m, 0.25 m
spacing, 0.40 m depth) and varies what a policy must generalise over: width, board thickness
(which sets the clearance under each ceiling), a front lip, a centre divider and the finish.

A ``ShelfDescription`` is what an agent may know of a real shelf: a small JSON file a user
measures once (``load_shelf_description``), built into the same geometry; ``"nominal"`` is the
shipped description of the tiered shelf (``shelves/nominal.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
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
    # The fixed frame; a ShelfDescription may give others.
    board_tops: tuple[float, float, float] = BOARD_TOPS  # top surfaces of the layers' boards
    top_z: float = TOP_BOARD_Z  # top surface of the board closing layer 3
    depth: float = DEPTH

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
    x_max = front_x + variant.depth - BACK_THICKNESS
    tops = variant.board_tops
    layers = []
    for i, (top, above) in enumerate(zip(tops, (*tops[1:], variant.top_z), strict=True), start=1):
        interior = Rect(x_min, x_max, -inner_y, inner_y)
        if variant.divider:
            half = DIVIDER_THICKNESS / 2
            comps = (Rect(x_min, x_max, -inner_y, -half), Rect(x_min, x_max, half, inner_y))
        else:
            comps = (interior,)
        layers.append(LayerLayout(i, top, above - t, interior, comps))
    return ShelfLayout(
        variant.name,
        variant.split,
        front_x,
        front_x + variant.depth,
        variant.width,
        variant.depth,
        tuple(layers),
    )


def add_shelf(spec: mujoco.MjSpec, variant: ShelfVariant, front_x: float) -> ShelfLayout:
    """Add ``variant`` (or a variant name) as a static body ``shelf`` whose open front is at
    ``x = front_x``."""
    variant = as_variant(variant)
    layout = shelf_layout(variant, front_x)
    body = spec.worldbody.add_body(name=SHELF_BODY)
    t, wt, w = variant.board_thickness, variant.wall_thickness, variant.width
    inner_y = w / 2 - wt
    x0, x1 = front_x, front_x + variant.depth
    bottom = variant.board_tops[0] - t  # underside of the lowest board: legs stop here
    top_z = variant.top_z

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

    for i, top in enumerate(variant.board_tops, start=1):
        box(f"board{i}", (x0, -inner_y, top - t), (x1 - BACK_THICKNESS, inner_y, top))
    box("top", (x0, -w / 2, top_z - t), (x1, w / 2, top_z))
    box("wall_left", (x0, inner_y, bottom), (x1, w / 2, top_z - t))
    box("wall_right", (x0, -w / 2, bottom), (x1, -inner_y, top_z - t))
    box("back", (x1 - BACK_THICKNESS, -inner_y, bottom), (x1, inner_y, top_z - t))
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


# -- a shelf as a user describes it ------------------------------------------------------------

# The shipped description (shelves/nominal.json, its "notes" say the same): the fixed frame and
# the envelope of the train variants, so that every solid of a train shelf lies inside the
# model's and a guard keeping the arm off the model keeps it off them: the thickest board (a
# lower ceiling), the highest lip, the widest outer width, and walls whose inner faces stand
# where the narrowest shelf's do (one thick slab covering every train shelf's walls and board
# ends; narrower inside than a wide shelf costs reach beside its walls, not safety). No divider:
# most shelves have none, and a modelled one would hold the hand off y = 0 on all of them.
NOMINAL = "nominal"
SHELVES_DIR = Path(__file__).parent / "shelves"
DESCRIBED_SPLIT = "described"  # the split of a variant built from a description
DESCRIBED_RGBA = (0.5, 0.5, 0.5, 1.0)  # what a guard's kinematic model is painted does not matter
_FIELDS = {  # field -> what the user measures, for the error messages
    "front_x": "x (m, world frame) of the shelf's open front edge",
    "board_tops": "heights (m) of the three layer boards' top surfaces, bottom first",
    "top_z": "height (m) of the top surface of the board closing the top layer",
    "depth": "m from the open front to the back panel's outer face",
    "width": "outer width (m) along y, walls included",
    "wall_thickness": "m; the side walls' inner faces are at +-(width / 2 - wall_thickness)",
    "board_thickness": "m; boards grow downward from their top surfaces",
    "lip_height": "m of a front lip standing on each board, 0 for none",
    "divider": "true if a full-height divider splits every layer at y = 0",
}
_OPTIONAL = {"name", "notes"}


@dataclasses.dataclass(frozen=True)
class ShelfDescription:
    """A shelf as measured once by a user (all lengths in m, world frame, the shelf's axes
    along the world's). ``variant()`` is the same geometry a ``ShelfVariant`` builds."""

    name: str
    front_x: float
    board_tops: tuple[float, float, float]
    top_z: float
    depth: float
    width: float
    wall_thickness: float
    board_thickness: float
    lip_height: float
    divider: bool
    notes: str = ""

    def variant(self) -> ShelfVariant:
        return ShelfVariant(
            name=self.name,
            split=DESCRIBED_SPLIT,
            width=self.width,
            board_thickness=self.board_thickness,
            wall_thickness=self.wall_thickness,
            lip_height=self.lip_height,
            divider=self.divider,
            rgba=DESCRIBED_RGBA,
            friction=0.5,
            board_tops=self.board_tops,
            top_z=self.top_z,
            depth=self.depth,
        )

    def layout(self) -> ShelfLayout:
        return shelf_layout(self.variant(), self.front_x)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["board_tops"] = list(self.board_tops)
        return out

    @classmethod
    def from_dict(cls, data: Any, source: str = "shelf description") -> ShelfDescription:
        """Checked field by field; a missing, unknown or out-of-range field is an InputError
        that names it and ``source``."""

        def bad(field: str, why: str) -> InputError:
            return InputError(f"{source}: field {field!r} {why} ({_FIELDS.get(field, field)})")

        if not isinstance(data, dict):
            raise InputError(f"{source}: expected a JSON object with fields {sorted(_FIELDS)}")
        unknown = sorted(set(data) - set(_FIELDS) - _OPTIONAL)
        if unknown:
            raise InputError(
                f"{source}: unknown field(s) {unknown}; expected {sorted(_FIELDS)} "
                f"(and optionally {sorted(_OPTIONAL)})"
            )
        for field in _FIELDS:
            if field not in data:
                raise bad(field, "is missing")

        def number(field: str, value: Any, lo: float, hi: float) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise bad(field, f"must be a number, got {value!r}")
            if not math.isfinite(value) or not lo <= value <= hi:
                raise bad(field, f"= {value!r} is outside [{lo}, {hi}]")
            return float(value)

        tops = data["board_tops"]
        if not isinstance(tops, list) or len(tops) != 3:
            raise bad("board_tops", f"must be a list of 3 heights, got {tops!r}")
        tops = tuple(number("board_tops", v, 0.0, 3.0) for v in tops)
        t = number("board_thickness", data["board_thickness"], 1e-3, 0.1)
        levels = (*tops, number("top_z", data["top_z"], 0.0, 3.5))
        if any(hi - lo <= t + 0.02 for lo, hi in zip(levels, levels[1:], strict=False)):
            raise bad(
                "board_tops",
                f"= {list(tops)} with top_z = {levels[-1]} must rise by more than "
                f"board_thickness + 2 cm per layer",
            )
        width = number("width", data["width"], 0.1, 5.0)
        wall = number("wall_thickness", data["wall_thickness"], 1e-3, 0.5)
        if wall >= width / 2 - 0.05:
            raise bad("wall_thickness", f"= {wall} leaves no room inside width = {width}")
        lip = number("lip_height", data["lip_height"], 0.0, 0.2)
        if lip >= min(b - a for a, b in zip(levels, levels[1:], strict=False)) - t:
            raise bad("lip_height", f"= {lip} reaches the board above")
        divider = data["divider"]
        if not isinstance(divider, bool):
            raise bad("divider", f"must be true or false, got {divider!r}")
        name, notes = data.get("name", "described"), data.get("notes", "")
        if not isinstance(name, str) or not name or not isinstance(notes, str):
            raise InputError(f"{source}: 'name' must be a non-empty string and 'notes' a string")
        return cls(
            name=name,
            front_x=number("front_x", data["front_x"], -5.0, 5.0),
            board_tops=tops,  # type: ignore[arg-type]
            top_z=levels[-1],
            depth=number("depth", data["depth"], 0.1, 2.0),
            width=width,
            wall_thickness=wall,
            board_thickness=t,
            lip_height=lip,
            divider=divider,
            notes=notes,
        )


def load_shelf_description(spec: str | Path) -> ShelfDescription:
    """``"nominal"`` (the shipped description of the tiered shelf) or a JSON file's path."""
    path = SHELVES_DIR / f"{NOMINAL}.json" if str(spec) == NOMINAL else Path(spec)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(
            f"shelf description {str(spec)!r} cannot be read ({e}); expected {NOMINAL!r} or a "
            f"JSON file with fields {sorted(_FIELDS)}"
        ) from e
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"shelf description {path} is not JSON ({e})") from e
    if isinstance(data, dict) and "name" not in data:
        data = {**data, "name": path.stem}
    return ShelfDescription.from_dict(data, str(path))


def as_variant(shelf: str | ShelfVariant | ShelfDescription) -> ShelfVariant:
    """A variant name, a variant or a description as the variant its geometry is built from."""
    if isinstance(shelf, ShelfDescription):
        return shelf.variant()
    if isinstance(shelf, ShelfVariant):
        return shelf
    if isinstance(shelf, str):
        return get_variant(shelf)
    raise InputError(
        f"shelf {shelf!r}: expected a variant name, a ShelfVariant or a ShelfDescription"
    )
