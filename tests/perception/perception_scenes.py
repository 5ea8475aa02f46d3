"""Hand-built scenes for the planner tests: small images with painted object ids."""

from __future__ import annotations

import numpy as np

from spacedex.perception import BlockRelation, ObjectTruth, SceneTruth, ViewTruth

H, W = 40, 60
NAMES = ("red soda can", "green cereal box", "blue cup", "yellow banana")


def paint(rects: list[tuple[int, int, int, int, int]]) -> np.ndarray:
    """seg (H, W): later rects overwrite earlier ones (nearer objects); rect = (idx, x1, y1, x2, y2)."""
    seg = np.full((H, W), -1, np.int32)
    for idx, x1, y1, x2, y2 in rects:
        seg[y1:y2, x1:x2] = idx
    return seg


def rgb_of(seg: np.ndarray) -> np.ndarray:
    palette = np.array([[200, 30, 30], [30, 160, 40], [40, 60, 220], [240, 220, 40]], np.uint8)
    rgb = np.full((*seg.shape, 3), 90, np.uint8)
    rgb[seg >= 0] = palette[seg[seg >= 0]]
    return rgb


def view(name: str, seg: np.ndarray, alone: dict[str, int]) -> ViewTruth:
    return ViewTruth(view=name, rgb=rgb_of(seg), seg=seg, unoccluded_pixels=alone)


def build_scene(relations: tuple[BlockRelation, ...] | None = None) -> SceneTruth:
    """The can (10x10 = 100 px alone in every view) is 90 % visible on the left, 40 % in front
    (the cereal box covers 6 of its 10 columns), hidden on the right. The cup sits on the box."""
    objects = (
        ObjectTruth("red soda can", "cylinder", 2, (0.60, 0.0, 0.60), (0.066, 0.066, 0.12)),
        ObjectTruth("green cereal box", "cuboid", 2, (0.50, 0.0, 0.63), (0.06, 0.19, 0.16)),
        ObjectTruth("blue cup", "cylinder", 2, (0.50, 0.0, 0.73), (0.08, 0.08, 0.09)),
        ObjectTruth("yellow banana", "spherical", 1, (0.55, 0.15, 0.33), (0.05, 0.18, 0.04)),
    )
    alone = {"red soda can": 100, "green cereal box": 150, "blue cup": 30, "yellow banana": 40}
    views = {
        "left": view("left", paint([(0, 20, 10, 30, 20), (1, 10, 12, 21, 30), (2, 10, 5, 16, 11)]), alone),
        "front": view("front", paint([(0, 20, 10, 30, 20), (1, 14, 12, 26, 30), (2, 15, 6, 21, 11), (3, 40, 32, 48, 37)]), alone),
        "right": view("right", paint([(0, 20, 10, 30, 20), (1, 15, 5, 35, 30)]), alone),
    }  # fmt: skip
    if relations is None:
        relations = (
            BlockRelation("green cereal box", "red soda can", "in_front_of"),
            BlockRelation("blue cup", "green cereal box", "on_top_of"),
        )
    return SceneTruth(objects=objects, views=views, relations=relations)


def images_of(scene: SceneTruth) -> dict[str, np.ndarray]:
    return {v: vt.rgb for v, vt in scene.views.items()}
