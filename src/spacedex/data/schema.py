"""The on-disk dataset schema (docs/CONTRACTS.md): array names, shapes, dtypes, episode fields."""

from __future__ import annotations

from typing import Any

import numpy as np

from spacedex.errors import InputError

SCHEMA_VERSION = 1
ZARR_NAME = "dataset.zarr"
STATS_NAME = "stats.safetensors"
EPISODE_ENDS = "meta/episode_ends"
PERTURBATIONS = (None, "drop", "misalign", "shelf_hit")
CATEGORIES = ("cuboid", "cylinder", "deformable", "spherical")

# Fixed dimensions of the robot; image size is a dataset attribute.
HEAD_VIEWS = ("left", "front", "right")
FRONT_VIEW = HEAD_VIEWS.index("front")
N_VIEWS = len(HEAD_VIEWS)
TACTILE_RAW_DIM = 60
TACTILE_DIM = 5
PROPRIO_DIM = 22
ACTION_DIM = 22

IMAGE_KEYS = ("head_rgb", "head_mask", "wrist_rgb")
# Episode records may carry these optional fields (set by ``spacedex collect``).
OPTIONAL_EPISODE_FIELDS = ("split", "failure", "steps", "cleared")


def robot_layout() -> dict[str, Any]:
    """What the stored arrays' columns mean: joint order and tactile layout, with a short hash.

    Deliberately not the hash of the robot's geometry (``expert.hand.robot_signature``): a
    tweak of a link's shape keeps old demonstrations usable, a change of joints or taxels does
    not (the columns would silently mean something else).
    """
    import hashlib

    from spacedex.sim.robot import FINGERS, JOINTS, TAXELS_PER_FINGER

    tactile = f"{len(FINGERS)}x{TAXELS_PER_FINGER}x3"
    text = ",".join(JOINTS) + "|" + ",".join(FINGERS) + "|" + tactile
    return {
        "n_joints": len(JOINTS),
        "tactile": tactile,
        "signature": hashlib.sha256(text.encode()).hexdigest()[:16],
    }


def describe_robot(robot: dict[str, Any] | None) -> str:
    if not robot:
        return "no robot signature"
    return f"{robot.get('n_joints')} joints, tactile {robot.get('tactile')}, signature {robot.get('signature')}"


def frame_spec(image_size: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Per-frame shape and dtype of every ``data/`` array."""
    s = image_size
    return {
        "head_rgb": ((N_VIEWS, s, s, 3), np.dtype(np.uint8)),
        "head_mask": ((N_VIEWS, s, s), np.dtype(np.uint8)),
        "wrist_rgb": ((s, s, 3), np.dtype(np.uint8)),
        "tactile_raw": ((TACTILE_RAW_DIM,), np.dtype(np.float32)),
        "tactile": ((TACTILE_DIM,), np.dtype(np.float32)),
        "proprio": ((PROPRIO_DIM,), np.dtype(np.float32)),
        "action": ((ACTION_DIM,), np.dtype(np.float32)),
        "timestamp": ((), np.dtype(np.float64)),
    }


# name -> (accepted types, required)
_EPISODE_FIELDS: dict[str, tuple[tuple[type, ...], bool]] = {
    "instruction": ((str,), True),
    "object": ((str,), True),
    "category": ((str,), True),
    "layer": ((int,), True),
    "shelf_variant": ((str,), True),
    "seed": ((int,), True),
    "success": ((bool,), True),
    "perturbation": ((str, type(None)), True),
    "perturbation_step": ((int, type(None)), True),
    "view": ((int,), False),  # the head view to train on, when not the largest mask's
    # The demo starts with the target's blockers already put aside (the grasp after removal).
    "cleared": ((bool,), False),
}


def validate_episode_meta(meta: dict[str, Any]) -> dict[str, Any]:
    """Check the per-episode record; extra keys are kept (they must be JSON-serialisable)."""
    if not isinstance(meta, dict):
        raise InputError(f"episode meta must be a dict, got {type(meta).__name__}")
    missing = sorted(k for k, (_, req) in _EPISODE_FIELDS.items() if req and k not in meta)
    if missing:
        raise InputError(f"episode meta is missing {missing}; required: {sorted(_EPISODE_FIELDS)}")
    out = dict(meta)
    for k, (types, _) in _EPISODE_FIELDS.items():
        if k not in out:
            continue
        v = out[k]
        if isinstance(v, np.generic):
            v = out[k] = v.item()
        # bool is an int subclass: keep "layer": True from passing as 1.
        if not isinstance(v, types) or (bool not in types and isinstance(v, bool)):
            names = [t.__name__ for t in types]
            raise InputError(f"episode meta {k!r}={v!r} must be of type {names}")
    if out["category"] not in CATEGORIES:
        raise InputError(f"episode meta category={out['category']!r}; expected one of {CATEGORIES}")
    if out["perturbation"] not in PERTURBATIONS:
        raise InputError(
            f"episode meta perturbation={out['perturbation']!r}; expected one of {PERTURBATIONS}"
        )
    if (out["perturbation"] is None) != (out["perturbation_step"] is None):
        raise InputError(
            "episode meta perturbation and perturbation_step must both be set or both null"
        )
    if out.get("view", 0) not in range(N_VIEWS):
        raise InputError(f"episode meta view={out['view']!r}; expected 0 .. {N_VIEWS - 1}")
    if out["layer"] not in (1, 2, 3):
        raise InputError(f"episode meta layer={out['layer']!r}; expected 1, 2 or 3")
    return out


def largest_mask_view(head_mask: np.ndarray) -> int:
    """The head view (index) where the target's mask covers most pixels: (3, H, W) -> 0..2."""
    mask = np.asarray(head_mask)
    return int(mask.reshape(mask.shape[0], -1).sum(1).argmax())


def is_recovery(meta: dict[str, Any]) -> bool:
    """A recovery demonstration: an injected perturbation followed by a correction."""
    return meta.get("perturbation") is not None


def validate_frames(frames: dict[str, Any], image_size: int) -> dict[str, np.ndarray]:
    """Check one episode's arrays (T leading) against the schema; returns contiguous arrays."""
    if not isinstance(frames, dict):
        raise InputError(f"episode frames must be a dict of arrays, got {type(frames).__name__}")
    spec = frame_spec(image_size)
    missing, unknown = sorted(set(spec) - set(frames)), sorted(set(frames) - set(spec))
    if missing or unknown:
        raise InputError(
            f"episode frames: missing {missing}, unknown {unknown}; expected exactly {sorted(spec)}"
        )
    out: dict[str, np.ndarray] = {}
    length = None
    for name, (shape, dtype) in spec.items():
        a = np.asarray(frames[name])
        if a.ndim != 1 + len(shape) or a.shape[1:] != shape:
            raise InputError(f"episode array {name!r} has shape {a.shape}; expected (T, *{shape})")
        if length is None:
            length = a.shape[0]
        elif a.shape[0] != length:
            raise InputError(
                f"episode array {name!r} has {a.shape[0]} frames; others have {length}"
            )
        if dtype == np.uint8:
            if a.dtype == np.bool_ and name == "head_mask":
                a = a.astype(np.uint8)
            if a.dtype != np.uint8:
                raise InputError(f"episode array {name!r} must be uint8, got {a.dtype}")
            if name == "head_mask" and a.size and a.max() > 1:
                raise InputError("episode array 'head_mask' must hold 0/1 values")
        else:
            if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                raise InputError(f"episode array {name!r} must be numeric, got {a.dtype}")
            a = a.astype(dtype, copy=False)
            if not np.isfinite(a).all():
                raise InputError(f"episode array {name!r} contains NaN or inf")
        out[name] = np.ascontiguousarray(a)
    if not length:
        raise InputError("an episode needs at least one frame")
    return out
