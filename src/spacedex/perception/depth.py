"""A masked object's 3-D point from one depth image: what an RGB-D head camera and the planner's
mask give a controller about where the target is, without the simulator's state.

Pinhole back-projection in MuJoCo's camera convention (x right, y up, looking along -z;
``mujoco.Renderer`` depth is the distance along the optical axis, image row 0 at the top). The
point is the per-axis median of the masked pixels' surface points, so a few mask pixels that
land on the board or wall behind the object do not pull it. It lies on the visible surface,
nearer the camera than the object's centre by up to its half depth.
"""

from __future__ import annotations

import numpy as np

from spacedex.errors import InputError


def mask_point(
    depth: np.ndarray, mask: np.ndarray, fovy_deg: float, cam_pos: np.ndarray, cam_rot: np.ndarray
) -> np.ndarray:
    """(3,) world point of the ``mask`` pixels of ``depth`` (H, W) seen by a camera at
    ``cam_pos`` (3,) with axes ``cam_rot`` (3, 3) (columns: right, up, backwards)."""
    depth, mask = np.asarray(depth, np.float64), np.asarray(mask).astype(bool)
    if depth.shape != mask.shape or depth.ndim != 2:
        raise InputError(f"depth {depth.shape} and mask {mask.shape} must be the same (H, W)")
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise InputError("the mask is empty: no pixel to place the object at")
    h, w = depth.shape
    focal = (h / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    z = depth[rows, cols]
    cam = np.stack(
        [(cols + 0.5 - w / 2) / focal * z, -(rows + 0.5 - h / 2) / focal * z, -z], axis=1
    )
    world = cam @ np.asarray(cam_rot, np.float64).T + np.asarray(cam_pos, np.float64)
    return np.median(world, axis=0)
