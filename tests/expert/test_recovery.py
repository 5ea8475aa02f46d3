"""Recovery perturbations: chosen per seed, injected in their phase, recorded, and they really
change the rollout; the wrapped expert re-plans afterwards."""

from __future__ import annotations

import numpy as np
import pytest

from spacedex.errors import InputError
from spacedex.expert.collect import run_episode
from spacedex.expert.recovery import (
    PERTURBATIONS,
    RecoveryConfig,
    RecoveryWrapper,
    choose_perturbation,
)
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv
from spacedex.sim.robot import N_ARM, home_qpos


class PhasedHold:
    """Stand-in expert: holds the home pose and walks through the side grasp's phase names on
    a fixed schedule, so the wrapper's logic is tested independently of the real script."""

    SCHEDULE = (("transit", 6), ("enter", 6), ("approach", 4), ("close", 4), ("lift", 20))

    def __init__(self) -> None:
        self.resets = 0
        self.phase = "idle"

    def reset(self, env) -> None:
        self.resets += 1
        self._t = 0

    def act(self, obs) -> np.ndarray:
        t, self._t = self._t, self._t + 1
        for name, n in self.SCHEDULE:
            if t < n:
                self.phase = name
                break
            t -= n
        else:
            self.phase = "done"
        q = home_qpos()
        if self.phase in ("close", "lift", "done"):
            q[N_ARM + 1 :] += 0.8  # fingers curled: something for a drop to open
        return q.astype(np.float32)


@pytest.fixture(scope="module")
def env():
    e = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=40))
    yield e
    e.close()


def _rollout(env, expert, seed: int, steps: int):
    obs, _ = env.reset(seed=seed, options={"split": "train"})
    expert.reset(env)
    proprio, actions, phases = [], [], []
    for _ in range(steps):
        a = expert.act(obs)
        phases.append(expert.phase)
        actions.append(a)
        obs, *_ = env.step(a)
        proprio.append(obs["proprio"].copy())
    return np.array(proprio), np.array(actions), phases


def test_choose_perturbation_is_deterministic_and_near_the_fraction() -> None:
    picks = [choose_perturbation(s, 0.05) for s in range(4000)]
    assert picks == [choose_perturbation(s, 0.05) for s in range(4000)]
    share = sum(p is not None for p in picks) / len(picks)
    assert 0.035 < share < 0.065
    assert {p for p in picks if p} == set(PERTURBATIONS)
    assert all(choose_perturbation(s, 0.0) is None for s in range(100))
    with pytest.raises(InputError, match="recovery fraction"):
        choose_perturbation(0, 1.5)
    with pytest.raises(InputError, match="perturbation 'wobble'"):
        RecoveryWrapper(PhasedHold(), "wobble")


@pytest.mark.parametrize(("kind", "phase"), [("misalign", "enter"), ("drop", "lift")])
def test_perturbation_is_injected_in_its_phase_and_changes_the_state(env, kind, phase) -> None:
    steps = 36
    base_p, base_a, _ = _rollout(env, PhasedHold(), seed=1, steps=steps)
    inner = PhasedHold()
    wrapped = RecoveryWrapper(inner, kind, rng_seed=1, cfg=RecoveryConfig(drop_after=2))
    p, a, phases = _rollout(env, wrapped, seed=1, steps=steps)
    s = wrapped.perturbation.step
    assert s is not None, f"{kind} was never injected"
    # Injected a few steps into its phase: the expert was in that phase just before.
    assert phases[s - 1] == phase and phases[s] == "perturb"
    assert np.array_equal(a[:s], base_a[:s])  # nothing changes before the injection
    assert not np.allclose(a[s], base_a[s])
    later = min(s + 4, steps - 1)
    if kind == "drop":  # the hand opens: hand joints move away from the unperturbed run
        assert np.abs(p[later, N_ARM:] - base_p[later, N_ARM:]).max() > 0.05
    else:  # the arm is pushed off its path
        assert np.abs(p[later, :N_ARM] - base_p[later, :N_ARM]).max() > 0.01
    # After the perturbation the expert re-plans from the current state.
    assert inner.resets == 2 and "perturb" not in phases[-3:]


def test_misalign_offset_is_lateral_and_up(env) -> None:
    wrapped = RecoveryWrapper(PhasedHold(), "misalign", rng_seed=3)
    obs, _ = env.reset(seed=1, options={"split": "train"})
    wrapped.reset(env)
    u = env.unwrapped
    site = []
    for _ in range(24):
        obs, *_ = env.step(wrapped.act(obs))
        site.append(u.data.site_xpos[u.world.robot.grasp_site].copy())
    params = wrapped.perturbation.params
    assert 0.02 <= abs(params["dy_m"]) <= 0.04 and 0.0 <= params["dz_m"] <= 0.02
    s = wrapped.perturbation.step
    moved = site[s + 6] - site[s - 1]
    assert np.sign(moved[1]) == np.sign(params["dy_m"]) and abs(moved[1]) > 0.01


def test_shelf_hit_with_the_side_grasp_expert(env) -> None:
    """The real expert: the flag and step land in the record, the perturbed frames differ
    from the unperturbed run of the same seed a few steps after injection, and the hit is
    light (no shelf_collision failure)."""
    record, frames = run_episode(env, 1, "train", 0.0, perturbation="shelf_hit")
    base, base_frames = run_episode(env, 1, "train", 0.0, perturbation=None)
    s = record["perturbation_step"]
    assert record["perturbation"] == "shelf_hit" and isinstance(s, int), record
    assert base["perturbation"] is None and base["perturbation_step"] is None
    n = min(len(frames["proprio"]), len(base_frames["proprio"]))
    assert s + 4 < n
    assert np.array_equal(frames["action"][:s], base_frames["action"][:s])
    assert np.abs(frames["proprio"][s + 4] - base_frames["proprio"][s + 4]).max() > 0.01
    assert record["failure"] != "shelf_collision"


@pytest.mark.slow
def test_drop_then_regrasp_with_the_side_grasp_expert() -> None:
    """Seed 3 on layer 1 is a bottle the side grasp lifts; a mid-lift drop is followed by a
    re-plan and a second grasp (measured: success at step ~209 instead of ~125)."""
    from spacedex.expert.side_grasp import SideGrasp

    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=300))
    try:
        obs, _ = env.reset(seed=3, options={"layer": 1})
        wrapped = RecoveryWrapper(SideGrasp(), "drop", rng_seed=3)
        wrapped.reset(env)
        phases = []
        while True:
            obs, _, term, trunc, info = env.step(wrapped.act(obs))
            phases.append(wrapped.phase)
            if term or trunc:
                break
        assert wrapped.perturbation.step is not None
        assert "transit" in phases[wrapped.perturbation.step :]  # re-planned from the start
        assert info["is_success"], info["failure"]
    finally:
        env.close()
