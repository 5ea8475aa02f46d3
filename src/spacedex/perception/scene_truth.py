"""Ground truth about a rendered scene, filled by the simulator for the planner's ``sim`` back-ends.

The env builds these (``env.unwrapped.scene_truth()``); the planner never reaches into MuJoCo.
World frame: robot base at the origin facing +x, shelf front at x ~ 0.42, boards at z 0.30 / 0.55 /
0.80 for layers 1..3 (see docs/CONTRACTS.md).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from spacedex.errors import InputError

RELATIONS = ("in_front_of", "beside", "on_top_of")
CATEGORIES = ("cuboid", "cylinder", "deformable", "spherical")


def _vec3(name: str, value: object) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except TypeError as e:
        raise InputError(f"{name}={value!r} must be a sequence of 3 numbers") from e
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise InputError(f"{name}={value!r} must be 3 finite numbers (x, y, z)")
    return out  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class ObjectTruth:
    """One object in the scene: natural-language name (unique in the scene) and its pose extent."""

    name: str
    category: str
    layer: int
    position: tuple[float, float, float]
    extents: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"ObjectTruth.name={self.name!r} must be a non-empty string")
        if self.category not in CATEGORIES:
            raise InputError(
                f"ObjectTruth({self.name!r}).category={self.category!r}; expected one of {list(CATEGORIES)}"
            )
        if not isinstance(self.layer, int | np.integer) or not 1 <= int(self.layer) <= 3:
            raise InputError(f"ObjectTruth({self.name!r}).layer={self.layer!r}; expected 1, 2 or 3")
        object.__setattr__(self, "layer", int(self.layer))
        object.__setattr__(
            self, "position", _vec3(f"ObjectTruth({self.name!r}).position", self.position)
        )
        ext = _vec3(f"ObjectTruth({self.name!r}).extents", self.extents)
        if min(ext) <= 0:
            raise InputError(f"ObjectTruth({self.name!r}).extents={ext} must all be > 0")
        object.__setattr__(self, "extents", ext)


@dataclasses.dataclass(frozen=True, eq=False)
class ViewTruth:
    """One head camera's render: RGB, per-pixel object index, and each object's unoccluded size.

    ``seg[r, c]`` is an index into ``SceneTruth.objects`` or -1 (shelf, robot, background).
    ``unoccluded_pixels[name]`` is how many pixels the object covers when rendered alone in this
    view, so visible / unoccluded is the fraction of it that is not hidden.
    """

    view: str
    rgb: np.ndarray
    seg: np.ndarray
    unoccluded_pixels: Mapping[str, int]

    def __post_init__(self) -> None:
        rgb, seg = np.asarray(self.rgb), np.asarray(self.seg)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(
                f"ViewTruth({self.view!r}).rgb has shape {rgb.shape} dtype {rgb.dtype}; "
                "expected (H, W, 3) uint8"
            )
        if seg.shape != rgb.shape[:2]:
            raise InputError(
                f"ViewTruth({self.view!r}).seg has shape {seg.shape}; expected {rgb.shape[:2]} "
                "(same H, W as rgb)"
            )
        if not np.issubdtype(seg.dtype, np.integer):
            raise InputError(f"ViewTruth({self.view!r}).seg dtype {seg.dtype}; expected int32")
        counts = {}
        for name, n in dict(self.unoccluded_pixels).items():
            if int(n) < 0:
                raise InputError(
                    f"ViewTruth({self.view!r}).unoccluded_pixels[{name!r}]={n} must be >= 0"
                )
            counts[str(name)] = int(n)
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "seg", seg.astype(np.int32, copy=False))
        object.__setattr__(self, "unoccluded_pixels", counts)


@dataclasses.dataclass(frozen=True)
class BlockRelation:
    """``blocker`` must be moved before ``target`` can be grasped, and how it is in the way."""

    blocker: str
    target: str
    relation: str

    def __post_init__(self) -> None:
        if self.relation not in RELATIONS:
            raise InputError(
                f"BlockRelation({self.blocker!r} -> {self.target!r}).relation={self.relation!r}; "
                f"expected one of {list(RELATIONS)}"
            )
        if self.blocker == self.target:
            raise InputError(f"BlockRelation: {self.blocker!r} cannot block itself")


@dataclasses.dataclass(frozen=True, eq=False)
class SceneTruth:
    objects: tuple[ObjectTruth, ...]
    views: Mapping[str, ViewTruth]
    relations: tuple[BlockRelation, ...] = ()

    def __post_init__(self) -> None:
        objects = tuple(self.objects)
        names = [o.name for o in objects]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(f"SceneTruth: object names must be unique; repeated: {dupes}")
        views = dict(self.views)
        n = len(objects)
        for key, vt in views.items():
            if vt.view != key:
                raise InputError(f"SceneTruth.views[{key!r}] holds a ViewTruth for {vt.view!r}")
            lo, hi = int(vt.seg.min(initial=-1)), int(vt.seg.max(initial=-1))
            if lo < -1 or hi >= n:
                raise InputError(
                    f"SceneTruth.views[{key!r}].seg has values in [{lo}, {hi}]; expected -1 or an "
                    f"index into the {n} objects"
                )
            unknown = sorted(set(vt.unoccluded_pixels) - set(names))
            if unknown:
                raise InputError(
                    f"SceneTruth.views[{key!r}].unoccluded_pixels names unknown objects {unknown}; "
                    f"objects: {names}"
                )
        relations = tuple(self.relations)
        for r in relations:
            for who in (r.blocker, r.target):
                if who not in names:
                    raise InputError(
                        f"BlockRelation names unknown object {who!r}; objects: {names}"
                    )
        object.__setattr__(self, "objects", objects)
        object.__setattr__(self, "views", views)
        object.__setattr__(self, "relations", relations)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise InputError(f"no object named {name!r} in the scene; objects: {list(self.names)}")

    def object(self, name: str) -> ObjectTruth:
        return self.objects[self.index(name)]
