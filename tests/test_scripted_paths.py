"""The agent's scripted arm paths: straight lines, the release beside the shelf, the carry
aside and the way home, solved on the kinematic model with a shelf."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.agent import AgentConfig
from spacedex.errors import InputError
from spacedex.expert.ik import ArmIK
from spacedex.scripted_paths import (
    carry_aside,
    home_posture,
    line_home,
    pullout_point,
    release_point,
    straight_line,
    turn,
)
from spacedex.sim.robot import home_qpos

STEP = AgentConfig().aside_step_m


def test_a_straight_line_ends_at_its_end_in_steps_no_longer_than_asked():
    start, end = np.zeros(3), np.array([0.1, -0.05, 0.03])
    line = straight_line(start, end, 0.02)
    np.testing.assert_allclose(line[-1], end)
    gaps = np.linalg.norm(np.diff(np.vstack([start, line]), axis=0), axis=1)
    assert gaps.max() <= 0.02 + 1e-12 and not np.allclose(line[0], start)
    assert len(straight_line(start, start, 0.02)) == 1  # a zero-length line is its end


def test_a_turn_ends_at_its_end_rotation_in_even_steps():
    a = np.eye(3)
    b = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    rots = turn(a, b, 4)
    np.testing.assert_allclose(rots[-1], b, atol=1e-12)
    angles = [np.degrees(np.arccos((np.trace(r) - 1) / 2)) for r in rots]
    np.testing.assert_allclose(angles, [22.5, 45.0, 67.5, 90.0], atol=1e-6)


def test_blockers_are_released_beside_the_half_of_the_shelf_they_came_from():
    release = AgentConfig().aside_release
    left = release_point(release, np.array([0.47, 0.14, 0.33]))
    right = release_point(release, np.array([0.47, -0.02, 0.33]))
    assert left[1] == -right[1] == abs(release[1])
    assert left[0] == right[0] == release[0] and left[2] == right[2] == release[2]


def test_the_pullout_point_is_in_front_of_the_shelf_at_the_held_height():
    inside = pullout_point(np.array([0.50, 0.1, 0.4]), front_x=0.38, pullout_x=0.12)
    np.testing.assert_allclose(inside, [0.26, 0.1, 0.41])
    outside = pullout_point(np.array([0.20, 0.1, 0.4]), front_x=0.38, pullout_x=0.12)
    assert outside[0] == 0.20  # already out: not pushed back in


def test_home_posture_names_a_robot_of_another_size():
    with pytest.raises(InputError, match="robot has 9 joints; the home posture has 22"):
        home_posture(9)


def test_the_carry_reaches_the_release_point_and_the_line_home_ends_at_home():
    ik = ArmIK("oak_plain")
    home = home_qpos()
    _, rot = ik.site_poses(home)
    held = ik.solve(home, np.array([0.45, 0.10, 0.60]), rot).q  # in the shelf, right half
    held[7:] += 0.4  # the hand closed on a blocker
    pos = ik.site_poses(held)[0]
    out = pullout_point(pos, ik.front_x, AgentConfig().aside_pullout_x)
    release = release_point(AgentConfig().aside_release, pos)
    carry = carry_aside(ik, held, pos, rot, out, release, STEP)
    sites = ik.site_poses(np.stack(carry))[0]
    assert all(np.array_equal(q[7:], held[7:]) for q in carry)  # the hand holds on
    # Ends out of the shelf, near the release point: the held orientation keeps the arm's
    # reach beside the shelf a few cm short of it (the object drops to the floor either way).
    assert sites[-1][0] < out[0] + 0.01
    assert np.linalg.norm(sites[-1] - release) < 0.06 < 0.3 < np.linalg.norm(pos - release)
    # Out first (x falls at the held y), then sideways at the pull-out height.
    first_out = int(np.argmin(np.abs(sites[:, 0] - out[0])))
    np.testing.assert_allclose(sites[: first_out + 1, 1], pos[1], atol=5e-3)
    assert np.abs(np.diff(sites, axis=0)).max() <= STEP + 5e-3
    back = line_home(ik, carry[-1], STEP, turning=True)
    # Home's site, not necessarily its joints (another elbow branch: the agent's joint blend
    # home follows).
    np.testing.assert_allclose(ik.site_poses(back[-1])[0], ik.site_poses(home)[0], atol=5e-3)


# The arm and hand as the expert held a blocker when val-100 trial 60's place-aside began
# (layer 1, walnut_divided): the carry's sideways line falls short of its corner there.
HELD_LOW = np.array(
    [
        2.6336,
        -2.0713,
        -1.7139,
        1.3814,
        2.518,
        0.9782,
        -2.8816,
        0.0,
        0.8187,
        0.8691,
        1.239,
        1.2138,
        1.3025,
        1.2849,
        1.2533,
        1.3736,
        1.2362,
        1.213,
        1.3025,
        0.4521,
        0.4737,
        0.488,
    ]
)


def test_each_carry_line_starts_where_the_last_one_ended():
    ik = ArmIK("walnut_divided")
    pos, rot = ik.site_poses(HELD_LOW)
    out = pullout_point(pos, ik.front_x, AgentConfig().aside_pullout_x)
    release = release_point(AgentConfig().aside_release, pos)
    carry = carry_aside(ik, HELD_LOW, pos, rot, out, release, STEP)
    sites = ik.site_poses(np.stack(carry))[0]
    # Started from the unreached corner instead, the next line's first step was 13 cm.
    assert np.linalg.norm(np.diff(sites, axis=0), axis=1).max() < 2 * STEP
    assert min(ik.shelf_distance_at(q) for q in carry) > 0.0


def test_pulled_toward_home_the_line_home_ends_on_homes_joints_not_only_its_site():
    ik = ArmIK("oak_plain")
    home = home_qpos()
    _, rot = ik.site_poses(home)
    held = ik.solve(home, np.array([0.45, -0.10, 0.35]), rot).q
    pos = ik.site_poses(held)[0]
    out = pullout_point(pos, ik.front_x, AgentConfig().aside_pullout_x)
    release = release_point(AgentConfig().aside_release, pos)
    carry = carry_aside(ik, held, pos, rot, out, release, STEP)
    gaps = {}
    for pulled in (False, True):
        back = line_home(ik, carry[-1], STEP, turning=True, toward_home=pulled)
        np.testing.assert_allclose(ik.site_poses(back[-1])[0], ik.site_poses(home)[0], atol=5e-3)
        gaps[pulled] = float(np.abs(back[-1][:7] - home[:7]).max())
    assert gaps[True] < 0.5 < gaps[False], gaps


def test_a_posture_of_another_size_is_refused_by_name():
    ik = ArmIK("oak_plain")
    home = home_qpos()
    pos, rot = ik.site_poses(home)
    with pytest.raises(ValueError, match=r"posture has shape \(7,\); expected the seed's, \(22,\)"):
        ik.solve(home, pos, rot, posture=home[:7])
