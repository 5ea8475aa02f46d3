"""Analytic signed distance fields of the object primitives (negative inside, zero on the surface).

Objects are unions of primitives in the object frame (the centre of the upright bounding box),
so an object's field is the minimum over its parts. Deformable flex shells are boxes whose walls
are a flex radius thick, i.e. rounded boxes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from spacedex.errors import InputError
from spacedex.sim.objects import SHELL_RADIUS, ObjectSpec

Field = Callable[[np.ndarray], np.ndarray]


def sdf_box(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def sdf_rounded_box(p: np.ndarray, half: np.ndarray, radius: float) -> np.ndarray:
    return sdf_box(p, np.asarray(half) - radius) - radius


def sdf_cylinder(p: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """Cylinder along z."""
    d = np.stack(
        [np.linalg.norm(p[..., :2], axis=-1) - radius, np.abs(p[..., 2]) - half_height], -1
    )
    return np.minimum(d.max(axis=-1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=-1)


def sdf_capsule(p: np.ndarray, radius: float, half_length: float) -> np.ndarray:
    """Capsule along z: a segment of half length ``half_length`` swept by ``radius``."""
    q = p.copy()
    q[..., 2] = np.clip(q[..., 2], -half_length, half_length)
    return np.linalg.norm(p - q, axis=-1) - radius


def sdf_sphere(p: np.ndarray, radius: float) -> np.ndarray:
    return np.linalg.norm(p, axis=-1) - radius


def sdf_ellipsoid(p: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Ellipsoid distance bound (k0 (k0 - 1) / k1): exact on the surface and on the axes."""
    radii = np.asarray(radii, dtype=float)
    k0 = np.linalg.norm(p / radii, axis=-1)
    k1 = np.linalg.norm(p / (radii * radii), axis=-1)
    return np.where(k1 > 1e-12, k0 * (k0 - 1.0) / np.maximum(k1, 1e-12), -radii.min())


def _part_field(type_: str, size: tuple[float, float, float], pos: np.ndarray) -> Field:
    a, b, c = size
    if type_ == "box":
        half = np.array([a, b, c])
        return lambda p: sdf_box(p - pos, half)
    if type_ == "cylinder":
        return lambda p: sdf_cylinder(p - pos, a, b)
    if type_ == "capsule":
        return lambda p: sdf_capsule(p - pos, a, b)
    if type_ == "sphere":
        return lambda p: sdf_sphere(p - pos, a)
    if type_ == "ellipsoid":
        radii = np.array([a, b, c])
        return lambda p: sdf_ellipsoid(p - pos, radii)
    raise InputError(
        f"unknown primitive {type_!r}; expected box, cylinder, capsule, sphere or ellipsoid"
    )


def object_sdf(obj: ObjectSpec) -> Field:
    """The object's signed distance field in its own frame; accepts points of shape (..., 3)."""
    if obj.deformable:
        half = np.asarray(obj.extents) / 2
        return lambda p: sdf_rounded_box(np.asarray(p, float), half, SHELL_RADIUS)
    fields = [_part_field(part.type, part.size, np.asarray(part.pos, float)) for part in obj.parts]
    if not fields:
        raise InputError(f"object {obj.key!r} has no parts and no shell; nothing to grasp")

    def field(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, float)
        return np.min(np.stack([f(p) for f in fields]), axis=0)

    return field


def sdf_gradient(field: Field, p: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """Unit outward normals by central differences, shape like ``p``."""
    p = np.asarray(p, float)
    g = np.zeros_like(p)
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        g[..., k] = (field(p + e) - field(p - e)) / (2 * eps)
    n = np.linalg.norm(g, axis=-1, keepdims=True)
    return g / np.maximum(n, 1e-12)
