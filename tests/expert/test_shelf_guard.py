"""ShelfGuard: commands clear of the shelf pass unchanged; a command into a board stops short
of it, on the robot's kinematic model of that shelf."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.expert.ik import ArmIK, ShelfGuard
from spacedex.sim.config import SimConfig
from spacedex.sim.robot import N_ARM, home_qpos

VARIANT = "oak_plain"
FINGERS_FORWARD = np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).astype(float)


def _board_top(ik: ArmIK, name: str) -> float:
    ik.shelf_distance_at(home_qpos())  # runs mj_forward on the IK model
    g = ik.model.geom(f"shelf/{name}").id
    return float(ik.configuration.data.geom_xpos[g][2] + ik.model.geom_size[g][2])


def _site(q: np.ndarray, dx: float) -> np.ndarray:
    ik = ArmIK(None)
    ik.shelf_distance_at(q)  # forward kinematics
    return ik.configuration.data.site_xpos[ik.robot.grasp_site] + np.array([dx, 0.0, 0.0])


@pytest.fixture(scope="module")
def ram():
    """Arm joints in front of layer 2, and joints with the grasp site 3 cm inside board 2."""
    cfg = SimConfig()
    shelf = ArmIK(VARIANT, cfg)
    free = ArmIK(None, cfg)
    top = _board_top(shelf, "board2")
    start = free.solve(
        home_qpos(), np.array([cfg.shelf_front_x - 0.15, 0.0, top + 0.1]), FINGERS_FORWARD,
        iterations=300,
    ).q  # fmt: skip
    inside = free.solve(
        start, np.array([cfg.shelf_front_x + 0.1, 0.0, top - 0.03]), FINGERS_FORWARD,
        iterations=300,
    ).q  # fmt: skip
    assert shelf.shelf_distance_at(start) > 0.02 and shelf.shelf_distance_at(inside) < 0
    return shelf, start, inside


def test_commands_clear_of_the_shelf_pass_unchanged(ram):
    shelf, start, _ = ram
    back = ArmIK(None).solve(start, _site(start, dx=-0.1), FINGERS_FORWARD, iterations=200).q
    guard = ShelfGuard(VARIANT)
    guard.reset(back)
    for u in np.linspace(0.0, 1.0, 12)[1:]:
        q = (1 - u) * back + u * start
        assert shelf.shelf_distance_at(q) > 0.01
        np.testing.assert_allclose(guard.filter(q), q, atol=1e-6)


def test_a_command_into_a_board_stops_short_of_it(ram):
    shelf, start, inside = ram
    guard = ShelfGuard(VARIANT, clearance=0.004)
    guard.reset(start)
    closest = np.inf
    for u in np.linspace(0.0, 1.0, 25)[1:]:
        q = (1 - u) * start + u * inside
        out = guard.filter(q)
        closest = min(closest, shelf.shelf_distance_at(out))
    assert shelf.shelf_distance_at(q) < 0  # the request ended inside the board
    # Never into the board (a step this coarse, 1/24 of the way, may overshoot the linearised
    # limit a little), and at the end held at the clearance.
    assert closest > 0.002
    assert shelf.shelf_distance_at(out) == pytest.approx(0.004, abs=5e-4)
    assert np.abs(out[:N_ARM] - start[:N_ARM]).max() > 0.05  # it went as far as it could


def test_filter_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        ShelfGuard(VARIANT).filter(home_qpos())


def test_the_hand_command_passes_through(ram):
    _, start, inside = ram
    guard = ShelfGuard(VARIANT)
    guard.reset(start)
    for u in np.linspace(0.0, 1.0, 8)[1:]:
        q = (1 - u) * start + u * inside
        q[N_ARM:] = 0.3 * u  # the fingers close on the way in
        np.testing.assert_array_equal(guard.filter(q)[N_ARM:], q[N_ARM:])


def test_braking_holds_a_fast_arm_further_from_the_board(ram):
    """Fed back its own commands as the measured joints (a perfect servo), the braking guard is
    still centimetres out when the plain one has reached its clearance, then creeps in."""
    shelf, start, inside = ram
    plain = ShelfGuard(VARIANT, clearance=0.004)
    braking = ShelfGuard(VARIANT, clearance=0.004, brake=3.0)
    plain.reset(start)
    braking.reset(start)
    now_p, now_b = start, start
    reached = None
    for k, u in enumerate(np.linspace(0.0, 1.0, 25)[1:]):
        q = (1 - u) * start + u * inside
        now_p, now_b = plain.filter(q, now_p), braking.filter(q, now_b)
        if reached is None and shelf.shelf_distance_at(now_p) < 0.0045:
            reached = k
            assert shelf.shelf_distance_at(now_b) > 0.004 + 0.002
    assert reached is not None
    for _ in range(30):  # the request stays inside the board: the arm slows, the margin shrinks
        now_b = braking.filter(inside, now_b)
    assert shelf.shelf_distance_at(now_b) == pytest.approx(0.004, abs=1e-3)


# -- with a described shelf instead of the scene's variant ---------------------------------------


def test_arm_ik_and_the_guard_take_a_description_or_a_variant(ram):
    from spacedex.sim.shelf import get_variant, load_shelf_description

    shelf, start, inside = ram
    nominal = load_shelf_description("nominal")
    ik = ArmIK(nominal)
    assert ik.front_x == nominal.front_x
    assert ik.shelf_distance_at(inside) < 0 < ik.shelf_distance_at(start)
    # A variant object is the same model as its name.
    assert ArmIK(get_variant(VARIANT)).shelf_distance_at(inside) == pytest.approx(
        shelf.shelf_distance_at(inside)
    )
    guard = ShelfGuard(nominal, clearance=0.004)
    guard.reset(start)
    for u in np.linspace(0.0, 1.0, 25)[1:]:
        out = guard.filter((1 - u) * start + u * inside)
    # Held off the nominal board, which is at least as thick as the exact one: off both.
    assert ik.shelf_distance_at(out) == pytest.approx(0.004, abs=5e-4)
    assert shelf.shelf_distance_at(out) >= 0.004 - 5e-4


def test_a_description_brings_its_own_front_edge(ram):
    import dataclasses

    from spacedex.sim.shelf import load_shelf_description

    _, _, inside = ram  # the grasp site 10 cm into the shelf, 3 cm into board 2
    nominal = load_shelf_description("nominal")
    moved = dataclasses.replace(nominal, front_x=nominal.front_x + 0.3)
    assert ArmIK(moved).front_x == pytest.approx(nominal.front_x + 0.3)
    assert ArmIK(nominal).shelf_distance_at(inside) < 0 < ArmIK(moved).shelf_distance_at(inside)
