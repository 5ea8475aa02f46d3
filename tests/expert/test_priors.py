"""Grasp priors: SDFs of primitives, kinematic closing, candidates, cache."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.expert import hand as hand_lib
from spacedex.expert import priors as P
from spacedex.expert import sdf
from spacedex.sim.objects import objects_for


def test_box_sdf_inside_negative_surface_zero():
    half = np.array([0.02, 0.03, 0.04])
    pts = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.03, 0.01], [0.05, 0, 0]])
    d = sdf.sdf_box(pts, half)
    assert d[0] == pytest.approx(-0.02)
    assert d[1] == pytest.approx(0.0, abs=1e-12)
    assert d[2] == pytest.approx(0.0, abs=1e-12)
    assert d[3] == pytest.approx(0.03)


@pytest.mark.parametrize(
    ("fn", "args", "surface", "inside"),
    [
        (sdf.sdf_cylinder, (0.03, 0.05), [0.03, 0, 0.01], [0, 0, 0]),
        (sdf.sdf_capsule, (0.02, 0.05), [0, 0, 0.07], [0, 0, 0.03]),
        (sdf.sdf_sphere, (0.04,), [0, 0.04, 0], [0.01, 0, 0]),
        (sdf.sdf_ellipsoid, (np.array([0.04, 0.03, 0.02]),), [0, 0, 0.02], [0, 0, 0]),
        (sdf.sdf_rounded_box, (np.array([0.03, 0.03, 0.05]), 0.002), [0.03, 0, 0], [0, 0, 0]),
    ],
)
def test_primitive_sdfs(fn, args, surface, inside):
    assert fn(np.array([surface], float), *args)[0] == pytest.approx(0.0, abs=1e-9)
    assert fn(np.array([inside], float), *args)[0] < 0
    assert fn(np.array([[0.5, 0.5, 0.5]]), *args)[0] > 0.3


def test_object_sdf_matches_extents():
    for cat in ("cuboid", "cylinder", "deformable", "spherical"):
        obj = objects_for("train", cat)[0]
        f = sdf.object_sdf(obj)
        hx = obj.extents[0] / 2
        assert f(np.zeros((1, 3)))[0] < 0
        assert f(np.array([[hx + 0.01, 0, 0]]))[0] == pytest.approx(0.01, abs=2e-3)


def test_fingers_stop_at_contact():
    obj = objects_for("train", "cuboid")[0]
    field = sdf.object_sdf(obj)
    mode = hand_lib.GRASP_MODES["power"]
    sweep = hand_lib.finger_points(mode)
    rot = P.approach_rotation(-1.0, 0.0, 0.0)
    pos = np.array([0.0, -obj.extents[1] / 2 - 0.02, 0.0]) - rot @ hand_lib.GRASP_SITE_IN_HAND
    stop, touched = P.close_fingers(field, sweep, rot, pos)
    assert touched[1:].any()
    for f in np.flatnonzero(touched):
        pts = sweep.points[stop[f], f] @ rot.T + pos
        gap = (field(pts) - sweep.radius).min()
        assert gap <= 0.0  # touching at the stop step
        if stop[f] > 0:  # and still free one step earlier
            prev = sweep.points[stop[f] - 1, f] @ rot.T + pos
            assert (field(prev) - sweep.radius).min() > 0.0


def test_ferrari_canny_opposed_vs_one_sided():
    pts = np.array([[0.03, 0, 0], [-0.03, 0, 0], [0, 0.03, 0.01]])
    normals = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert P.ferrari_canny(pts, normals) > 0
    same = np.array([[0.03, 0, 0], [0.03, 0.01, 0], [0.03, 0, 0.01]])
    assert P.ferrari_canny(same, np.tile([1.0, 0, 0], (3, 1))) == 0.0


# Known gap (see docs/expert.md): every candidate is a side grasp, whose 8.8 cm palm cannot
# clear the board beside small fruit, so that category gets no candidates yet.
_NO_SIDE_GRASP = pytest.mark.xfail(strict=True, reason="side grasps only; small fruit get none")


@pytest.mark.parametrize(
    "cat",
    [
        "cuboid",
        "cylinder",
        "deformable",
        pytest.param("spherical", marks=_NO_SIDE_GRASP),
    ],
)
def test_priors_nonempty_deterministic_and_reachable(cat, tmp_path, monkeypatch):
    monkeypatch.setenv("SPACEDEX_CACHE", str(tmp_path))
    obj = objects_for("train", cat)[0]
    a = P.load_priors(obj.key, n_samples=60)
    assert len(a) > 0
    b = P.compute_priors(obj, n_samples=60)
    np.testing.assert_array_equal(a.hand_pose, b.hand_pose)
    # every kept candidate passes the IK at the reference placement
    assert P.ik_filter(obj, a.arrays()).all()


def test_cache_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("SPACEDEX_CACHE", str(tmp_path))
    obj = objects_for("train", "cylinder")[0]
    a = P.load_priors(obj.key, n_samples=40)
    files = sorted(p.name for p in (tmp_path / "priors").iterdir())
    assert any(f.endswith(".npz") for f in files) and any(f.endswith(".json") for f in files)
    called = []
    monkeypatch.setattr(P, "compute_priors", lambda *a, **k: called.append(1))
    b = P.load_priors(obj.key, n_samples=40)
    assert not called
    np.testing.assert_array_equal(a.quality, b.quality)
