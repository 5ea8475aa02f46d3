"""solve_path on the robot's kinematic model: paths with one orientation per point."""

import numpy as np
import pytest

from spacedex.expert.ik import ArmIK, solve_path
from spacedex.sim.robot import home_qpos


@pytest.fixture(scope="module")
def ik():
    return ArmIK(None)


def test_solve_path_follows_one_orientation_per_point(ik):
    home = np.asarray(home_qpos(), float)
    pos, rot = ik.site_poses(home)
    # Rotate about the world z axis by up to 0.4 rad while moving 6 cm forward.
    angles = np.linspace(0.08, 0.4, 5)
    rots = np.stack([_about_z(a) @ rot for a in angles])
    line = pos + np.linspace(0.012, 0.06, 5)[:, None] * np.array([1.0, 0.0, 0.0])
    path, ok = solve_path(ik, home, line, rots)
    assert ok and len(path) == 5
    got_pos, got_rot = ik.site_poses(np.stack(path))
    np.testing.assert_allclose(got_pos, line, atol=5e-3)
    for r, want in zip(got_rot, rots, strict=True):
        assert _angle(r, want) < 0.05
    with pytest.raises(ValueError, match=r"shape \(3, 3, 3\).*\(5, 3, 3\)"):
        solve_path(ik, home, line, rots[:3])  # neither one rotation nor one per point


def _about_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1.0, 1.0)))
