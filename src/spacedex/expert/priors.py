"""Grasp priors: hundreds of candidate hand poses and finger closures per object, from its SDF.

For every object a deterministic sampler draws side grasps that reach through the shelf's open
front (fingers roughly along +x, yaw and pitch spread, palm on either side of the object), places
the palm just off the surface along the palm normal, closes each finger kinematically until its
phalanx points meet the distance field, and scores the contacts. A candidate is kept when

* its grasp-wrench space contains the origin (force closure with friction cones, mu = 0.5) or,
  failing that for every candidate, by the opposition score below; the score is the
  Ferrari-Canny epsilon (radius of the largest origin-centred ball in the convex hull of the
  contact wrenches, torques scaled by 1 / 5 cm) plus a small contact-spread term; and
* the arm reaches it: an IK solve for the object at a reference placement (layer 2, mid-shelf).

Results are cached on disk under ``$SPACEDEX_CACHE`` (default ``~/.cache/spacedex``), keyed by
the object key, the robot signature and the sampler version, written atomically.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from spacedex.errors import InputError
from spacedex.expert import hand as hand_lib
from spacedex.expert.sdf import object_sdf, sdf_gradient
from spacedex.io import atomic_write_bytes, atomic_write_json
from spacedex.sim.objects import ObjectSpec, get_object

PRIORS_VERSION = 4
FRICTION = 0.5
TORQUE_SCALE = 0.05  # m: torques / this length are comparable to forces
PALM_GAP = 0.004  # m between palm face and the object surface before closing
REFERENCE_SHELF = "oak_plain"
REFERENCE_LAYER_Z = 0.55


@dataclasses.dataclass(frozen=True)
class GraspPriors:
    """Candidates of one object, object frame. N candidates:

    hand_pose (N, 4, 4): hand body frame in the object frame; site_pose (N, 4, 4) the grasp
    site's; preshape / closed (N, 15) hand joints (closed = where the kinematic closure stopped);
    mode (N,) index into ``hand.GRASP_MODES``; side (N,) -1 palm faces +y (hand on -y),
    +1 the opposite; azimuth / pitch (N,) approach angles in the object frame, rad;
    quality (N,), force_closure (N,) bool, n_contacts (N,).
    """

    key: str
    hand_pose: np.ndarray
    site_pose: np.ndarray
    preshape: np.ndarray
    closed: np.ndarray
    mode: np.ndarray
    side: np.ndarray
    azimuth: np.ndarray
    pitch: np.ndarray
    quality: np.ndarray
    force_closure: np.ndarray
    n_contacts: np.ndarray

    def __len__(self) -> int:
        return len(self.quality)

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "key"}


MODE_NAMES = tuple(hand_lib.GRASP_MODES)


def approach_rotation(side: float, azimuth: float, pitch: float) -> np.ndarray:
    """Hand axes (columns: palm normal, thumb side, fingers) of a side grasp.

    side -1: palm faces +y, thumb up; +1: palm faces -y, thumb down. Fingers point along +x,
    turned by ``azimuth`` about z and tilted down by ``pitch``.
    """
    if side < 0:
        base = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    else:
        base = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    return Rotation.from_euler("zy", [azimuth, pitch]).as_matrix() @ base


def _pose(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, pos
    return t


def _transform(points: np.ndarray, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return points @ rot.T + pos


def ferrari_canny(points: np.ndarray, normals: np.ndarray, mu: float = FRICTION) -> float:
    """Epsilon quality of point contacts with Coulomb friction (8-edge cones); 0 without closure.

    ``normals`` point out of the object; contact forces push inwards (along -normal).
    """
    if len(points) < 2:
        return 0.0
    centre = points.mean(axis=0)
    wrenches = []
    for p, n in zip(points, normals, strict=True):
        inward = -n / np.linalg.norm(n)
        t1 = np.cross(inward, [1.0, 0.0, 0.0] if abs(inward[0]) < 0.9 else [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(inward, t1)
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            f = inward + mu * (np.cos(a) * t1 + np.sin(a) * t2)
            f /= np.linalg.norm(f)
            wrenches.append(np.concatenate([f, np.cross(p - centre, f) / TORQUE_SCALE]))
    try:
        hull = ConvexHull(np.asarray(wrenches))
    except QhullError:
        return 0.0
    # Facet equations: normal . x + offset <= 0 inside; the origin's distance is -offset.
    offsets = -hull.equations[:, -1]
    return float(max(offsets.min(), 0.0))


def close_fingers(
    field, fingers: hand_lib.FingerPoints, rot: np.ndarray, pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sweep each finger from the pre-shape until its points meet the field.

    Returns per finger the stop index into ``fingers.s`` (K - 1: never touched) and whether it
    touched.
    """
    k, nf, npnt, _ = fingers.points.shape
    d = field(_transform(fingers.points.reshape(-1, 3), rot, pos)).reshape(k, nf, npnt)
    gap = (d - fingers.radius[None, None, :]).min(axis=-1)  # (K, 5)
    hit = gap <= 0.0
    touched = hit.any(axis=0)
    stop = np.where(touched, hit.argmax(axis=0), k - 1)
    return stop, touched


def _place_palm(field, palm: np.ndarray, pre_pts: np.ndarray, pre_rad: np.ndarray, rot, pos0):
    """Back the hand off along its palm normal until the palm is PALM_GAP off the surface and no
    pre-shaped finger touches the object; None if that needs more than 12 cm."""
    normal = rot[:, 0]
    for t in np.arange(-0.04, 0.12, 0.002):
        pos = pos0 - t * normal
        if field(_transform(palm, rot, pos)).min() < PALM_GAP:
            continue
        if (field(_transform(pre_pts, rot, pos)) - pre_rad).min() < 0.002:
            continue
        return pos
    return None


def synthesize(obj: ObjectSpec, n_samples: int = 600, seed: int = 0) -> dict[str, np.ndarray]:
    """All scored candidates (before the IK filter), as arrays."""
    field = object_sdf(obj)
    rng = np.random.default_rng([seed, *obj.key.encode()])
    half = np.asarray(obj.extents) / 2
    palm = hand_lib.palm_points()
    modes = hand_lib.modes_for(obj.category)
    sweeps = {m.name: hand_lib.finger_points(m) for m in modes}
    volumes = {m.name: hand_lib.hand_volume_points(np.asarray(m.preshape)) for m in modes}
    rows: dict[str, list] = {k: [] for k in GraspPriors.__dataclass_fields__ if k != "key"}
    for _ in range(n_samples):
        mode = modes[int(rng.integers(len(modes)))]
        sweep = sweeps[mode.name]
        side = -1.0 if rng.random() < 0.5 else 1.0
        az = float(rng.uniform(-0.9, 0.9))
        pitch = float(rng.uniform(0.0, 0.25))
        rot = approach_rotation(side, az, pitch)
        # Grasp site high enough that the palm (8.8 cm across, vertical in a side grasp) clears
        # the board, near mid-height for tall objects; from the object's front half to its
        # centre along the fingers.
        lo = max(0.065, 0.35 * obj.extents[2])
        h = float(rng.uniform(lo, max(lo + 0.01, 0.6 * obj.extents[2]))) - half[2]
        depth = float(rng.uniform(-0.5, 0.2)) * min(half[0], half[1])
        site_target = np.array([0.0, 0.0, h]) + depth * rot[:, 2]
        pos0 = site_target - rot @ hand_lib.GRASP_SITE_IN_HAND
        pre_pts = sweep.points[0].reshape(-1, 3)
        pre_rad = np.tile(sweep.radius, sweep.points.shape[1])
        pos = _place_palm(field, palm, pre_pts, pre_rad, rot, pos0)
        if pos is None:
            continue
        # Objects stand on a board: the open hand must stay above the object's bottom face.
        vol = _transform(volumes[mode.name], rot, pos)
        if vol[:, 2].min() < -half[2] + hand_lib.HAND_POINT_RADIUS - 0.001:
            continue
        stop, touched = close_fingers(field, sweep, rot, pos)
        if touched.sum() < 2 or not touched[0]:
            continue  # no thumb opposition or a single finger: not a grasp
        contacts, normals = [], []
        for f in np.flatnonzero(touched):
            p = _transform(sweep.points[stop[f], f], rot, pos)
            i = int(np.argmin(field(p) - sweep.radius))
            contacts.append(p[i])
        palm_w = _transform(palm, rot, pos)
        near = palm_w[field(palm_w) < PALM_GAP + 0.004]
        if len(near):
            contacts.append(near.mean(axis=0))
        contacts = np.asarray(contacts)
        normals = sdf_gradient(field, contacts)
        eps = ferrari_canny(contacts, normals)
        spread = float(np.linalg.norm(contacts - contacts.mean(0), axis=1).mean())
        pre, closed = np.asarray(mode.preshape), np.asarray(mode.closed)
        q_closed = pre.copy()
        for f, sl in enumerate(hand_lib.FINGER_SLICES):
            s = sweep.s[stop[f]]
            q_closed[sl] = pre[sl] + s * (closed[sl] - pre[sl])
        hp = _pose(rot, pos)
        rows["hand_pose"].append(hp)
        rows["site_pose"].append(_pose(rot, pos + rot @ hand_lib.GRASP_SITE_IN_HAND))
        rows["preshape"].append(pre)
        rows["closed"].append(q_closed)
        rows["mode"].append(MODE_NAMES.index(mode.name))
        rows["side"].append(side)
        rows["azimuth"].append(az)
        rows["pitch"].append(pitch)
        rows["quality"].append(eps + 0.1 * spread)
        rows["force_closure"].append(eps > 0)
        rows["n_contacts"].append(len(contacts))
    if not rows["quality"]:
        raise InputError(f"no grasp candidate closed on object {obj.key!r}; check its geometry")
    return {
        k: np.asarray(
            v, dtype=np.float64 if k not in ("mode", "n_contacts", "force_closure") else None
        )
        for k, v in rows.items()
    }


def _reference_world(obj: ObjectSpec) -> np.ndarray:
    return _pose(np.eye(3), np.array([0.55, 0.0, REFERENCE_LAYER_Z + obj.extents[2] / 2]))


def ik_filter(obj: ObjectSpec, rows: dict[str, np.ndarray]) -> np.ndarray:
    """Mask of candidates whose grasp-site pose the arm reaches at the reference placement
    (mid-shelf on layer 2, object yaw 0)."""
    from spacedex.expert.ik import ArmIK, ready_pose

    # Kinematic reach only: shelf collisions depend on the scene and are checked when planning.
    ik = ArmIK(None)
    world = _reference_world(obj)
    ok = np.zeros(len(rows["quality"]), bool)
    for i, site in enumerate(rows["site_pose"]):
        target = world @ site
        seed_q = ready_pose(ik, target[:3, 3], target[:3, :3])
        res = ik.solve(seed_q, target[:3, 3], target[:3, :3], iterations=120)
        ok[i] = res.ok
    return ok


def cache_dir() -> Path:
    return Path(os.environ.get("SPACEDEX_CACHE", Path.home() / ".cache" / "spacedex")) / "priors"


def _cache_paths(key: str, n_samples: int) -> tuple[Path, Path]:
    tag = f"{key}-{hand_lib.robot_signature()}-v{PRIORS_VERSION}-n{n_samples}"
    d = cache_dir()
    return d / f"{tag}.npz", d / f"{tag}.json"


def compute_priors(obj: ObjectSpec, n_samples: int = 600) -> GraspPriors:
    rows = synthesize(obj, n_samples)
    keep = ik_filter(obj, rows)
    fc = rows["force_closure"].astype(bool)
    # Force closure first; objects where no candidate reaches it keep their best-opposition half.
    if (keep & fc).any():
        keep &= fc
    else:
        keep &= rows["quality"] >= np.median(rows["quality"][keep]) if keep.any() else keep
    if not keep.any():
        raise InputError(f"no grasp candidate of {obj.key!r} passed the quality and IK tests")
    order = np.argsort(-rows["quality"][keep], kind="stable")
    return GraspPriors(obj.key, **{k: v[keep][order] for k, v in rows.items()})


def load_priors(key: str, n_samples: int = 600, *, use_cache: bool = True) -> GraspPriors:
    """The priors of object ``key``, from the cache when present (computed and cached if not)."""
    obj = get_object(key)
    npz, meta = _cache_paths(key, n_samples)
    if use_cache and npz.exists() and meta.exists():
        with np.load(npz) as f:
            return GraspPriors(key, **{k: f[k] for k in f.files})
    priors = compute_priors(obj, n_samples)
    if use_cache:
        buf = io.BytesIO()
        np.savez_compressed(buf, **priors.arrays())
        atomic_write_bytes(npz, buf.getvalue())
        atomic_write_json(
            meta,
            {
                "key": key,
                "robot_signature": hand_lib.robot_signature(),
                "version": PRIORS_VERSION,
                "n_samples": n_samples,
                "n_candidates": len(priors),
                "force_closure": int(priors.force_closure.sum()),
            },
        )
    return priors


def priors_info(priors: GraspPriors) -> str:
    return json.dumps(
        {
            "key": priors.key,
            "n": len(priors),
            "modes": {MODE_NAMES[m]: int((priors.mode == m).sum()) for m in np.unique(priors.mode)},
            "best_quality": float(priors.quality.max()),
        }
    )
