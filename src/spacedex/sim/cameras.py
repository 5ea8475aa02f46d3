"""The three fixed external cameras and headless rendering of RGB, depth and segmentation.

Rendering on CPU (EGL on llvmpipe) is dominated by shadows, reflections and multisampling, so
all three are off: about 20 ms for a 518² frame instead of 0.6 s.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from spacedex.sim.config import HEAD_CAMERAS

# Where each external camera sits relative to the shelf's front-centre point, metres.
_CAMERA_OFFSETS = {
    "left": (-0.48, 0.52, 0.24),
    "front": (-0.62, 0.18, 0.62),
    "right": (-0.48, -0.52, 0.24),
}
_AIM_HEIGHT = 0.60
_HIDDEN_GROUP = 5  # not drawn under MuJoCo's default visual options (groups 0-2 are)  # between layers 1 and 3, so all three layers are in view


def camera_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Orientation of a MuJoCo camera at ``pos`` looking at ``target`` with world +z up."""
    back = pos - target
    back = back / np.linalg.norm(back)  # a MuJoCo camera looks along its -z axis
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right = right / np.linalg.norm(right)
    up = np.cross(back, right)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([right, up, back]).ravel())
    return q


def add_external_cameras(
    spec: mujoco.MjSpec, shelf_front_x: float, shelf_depth: float, fovy_deg: float
) -> dict[str, tuple[float, float, float]]:
    """Add the left, front and right cameras aimed at the shelf; returns their positions."""
    target = np.array([shelf_front_x + shelf_depth / 2, 0.0, _AIM_HEIGHT])
    placed = {}
    for name in HEAD_CAMERAS:
        dx, dy, dz = _CAMERA_OFFSETS[name]
        pos = np.array([shelf_front_x + dx, dy, _AIM_HEIGHT + dz])
        cam = spec.worldbody.add_camera()
        cam.name = name
        cam.pos = pos
        cam.quat = camera_quat(pos, target)
        cam.fovy = fovy_deg
        placed[name] = tuple(float(v) for v in pos)
    return placed


def configure_fast_visuals(spec: mujoco.MjSpec) -> None:
    """Cheap visual settings for CPU rendering: no shadows, no MSAA, coarse tessellation."""
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.quality.numslices = 12
    spec.visual.quality.numstacks = 6
    spec.visual.headlight.ambient = (0.45, 0.45, 0.45)
    spec.visual.headlight.diffuse = (0.5, 0.5, 0.5)
    spec.visual.headlight.specular = (0.0, 0.0, 0.0)


def _open_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, size, size)
    except Exception as gl_error:
        # MuJoCo binds its GL back-end when first imported, so this cannot be fixed from here.
        raise RuntimeError(
            f"could not open a {os.environ.get('MUJOCO_GL', 'default')!r} GL context for "
            "rendering. Headless machines need MUJOCO_GL=egl (libegl1, libgl1-mesa-dri) or "
            "MUJOCO_GL=osmesa (libosmesa6) set before mujoco is first imported: export it, or "
            f"import spacedex before mujoco. Cause: {gl_error}"
        ) from gl_error


class CameraRig:
    """Renders named cameras of one model at a square resolution; segmentation maps to objects."""

    def __init__(
        self,
        model: mujoco.MjModel,
        size: int,
        seg_lookup: dict[tuple[int, int], int] | None = None,
    ) -> None:
        if model.vis.global_.offwidth < size or model.vis.global_.offheight < size:
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
            model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        self.model = model
        self.size = size
        self.renderer = _open_renderer(model, size)
        flags = self.renderer.scene.flags
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):  # fmt: skip
            flags[flag] = 0
        self._seg_scratch = np.empty((size, size, 2), dtype=np.int32)
        self.set_segmentation_lookup(seg_lookup or {})

    def set_segmentation_lookup(self, seg_lookup: dict[tuple[int, int], int]) -> None:
        """``(objtype, objid) -> object index``; every other pixel maps to -1."""
        n_types = int(max(mujoco.mjtObj.__members__.values(), key=int)) + 1
        n_ids = max([self.model.ngeom, self.model.nflex, 1] + [i + 1 for _, i in seg_lookup])
        table = np.full((n_types + 1, n_ids + 1), -1, dtype=np.int32)
        for (objtype, objid), index in seg_lookup.items():
            table[objtype + 1, objid + 1] = index
        self._seg_table = table
        self._seg_flat = table.ravel()
        self._seg_cols = np.int32(table.shape[1])
        self._lookup = dict(seg_lookup)

    def rgb(self, data: mujoco.MjData, camera: str, out: np.ndarray | None = None) -> np.ndarray:
        self.renderer.update_scene(data, camera=camera)
        return self.renderer.render(out=out)  # a fresh array unless ``out`` is given

    def depth(self, data: mujoco.MjData, camera: str, out: np.ndarray | None = None) -> np.ndarray:
        self.renderer.enable_depth_rendering()
        try:
            self.renderer.update_scene(data, camera=camera)
            return self.renderer.render(out=out)  # float32 metres
        finally:
            self.renderer.disable_depth_rendering()

    def segmentation(
        self, data: mujoco.MjData, camera: str, out: np.ndarray | None = None
    ) -> np.ndarray:
        """(H, W) int32 object index per pixel, -1 for the robot, shelf and background."""
        self.renderer.enable_segmentation_rendering()
        try:
            self.renderer.update_scene(data, camera=camera)
            seg = self.renderer.render(out=self._seg_scratch)
        finally:
            self.renderer.disable_segmentation_rendering()
        # One gather through a padded, flattened table: background (-1, -1) reads entry 0 (-1).
        flat = seg[..., 1] * self._seg_cols
        flat += seg[..., 0]
        flat += self._seg_cols + 1
        return self._seg_flat.take(flat, out=out)

    def segmentation_alone(self, data: mujoco.MjData, camera: str, index: int) -> np.ndarray:
        """Segmentation with every geom and flex but object ``index`` hidden: its unoccluded
        silhouette, used to measure how much of it the other objects and the shelf hide."""
        m = self.model
        keep_geoms = [
            i for (t, i), k in self._lookup.items() if k == index and t == mujoco.mjtObj.mjOBJ_GEOM
        ]
        keep_flex = [
            i for (t, i), k in self._lookup.items() if k == index and t == mujoco.mjtObj.mjOBJ_FLEX
        ]
        geom_group, flex_group = m.geom_group.copy(), m.flex_group.copy()
        try:
            m.geom_group[:] = _HIDDEN_GROUP
            m.geom_group[keep_geoms] = geom_group[keep_geoms]
            m.flex_group[:] = _HIDDEN_GROUP
            m.flex_group[keep_flex] = flex_group[keep_flex]
            return self.segmentation(data, camera)
        finally:
            m.geom_group[:] = geom_group
            m.flex_group[:] = flex_group

    def count_alone(self, data: mujoco.MjData, camera: str, index: int) -> int:
        return int((self.segmentation_alone(data, camera, index) == index).sum())

    def close(self) -> None:
        self.renderer.close()
