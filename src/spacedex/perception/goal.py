"""What the controller is told about its goal, as numbers: the goal vector.

A robot has, at the start of a sub-task, the planner's mask of the object in its chosen head
view, that view's depth image and calibration, and the object's name. From them:

    [ x, y, z, half_x, half_y, top_z, bottom_z | category one-hot (4) ]   (GOAL_DIM,)

the visible surface's point and size (``perception.depth.mask_geometry_3d``, world frame) and
the category the name implies (``sim.objects.category_of_name``). Nothing here reads the
simulator's state: the same function serves training (scenes rebuilt from their seeds), the
simulated agent and a real robot.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from spacedex.data.schema import CATEGORIES
from spacedex.errors import InputError
from spacedex.perception.depth import GOAL_GEOMETRY, mask_geometry_3d, mask_points

GOAL_FIELDS = (*GOAL_GEOMETRY, *(f"is_{c}" for c in CATEGORIES))
GOAL_DIM = len(GOAL_FIELDS)


@dataclasses.dataclass(frozen=True)
class HeadCamera:
    """A calibrated head camera: vertical field of view, position and axes (columns: right,
    up, backwards; MuJoCo's camera frame)."""

    fovy_deg: float
    pos: np.ndarray  # (3,)
    rot: np.ndarray  # (3, 3)


def goal_vector(
    depth: np.ndarray, mask: np.ndarray, camera: HeadCamera, name_or_category: str
) -> np.ndarray:
    """(GOAL_DIM,) float32 goal vector of the ``mask`` pixels of ``depth`` (H, W), for an object
    called ``name_or_category`` (a category of CATEGORIES, or an object name)."""
    from spacedex.sim.objects import category_of_name

    category = name_or_category
    if category not in CATEGORIES:
        category = category_of_name(name_or_category)
    points = mask_points(depth, mask, camera.fovy_deg, camera.pos, camera.rot)
    if not np.isfinite(points).all():
        raise InputError("the depth image has non-finite values under the mask")
    one_hot = [float(category == c) for c in CATEGORIES]
    return np.concatenate([mask_geometry_3d(points), one_hot]).astype(np.float32)
