"""The fast chunk path (closed-form DDIM, the steps' adaLN in one call, fused products, the free
IK in closed form) against the previous implementation, kept callable as ``fast=False`` /
``reference=True``: on the shipped controller's real observations the same chunk bit for bit
(sampling) and to 1e-9 rad (decoding, float32 output: identical in practice)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from diffusers import DDIMScheduler
from policy_helpers import make_batch, make_obs, make_tiny_policy

from spacedex.demo import SHIPPED_CHECKPOINT
from spacedex.evaluation.seeds import SEED_SETS, trial_spec
from spacedex.policy import fused, load_policy
from spacedex.policy.sampling import ddim_coefficients, ddim_update

DECODE_ATOL = 1e-9  # the same rows decoded both ways, rad (measured: 0 after float32)


@pytest.fixture(scope="module")
def shipped():
    return load_policy(SHIPPED_CHECKPOINT)


@pytest.fixture(scope="module")
def scene_obs(shipped):
    """Observations of a val-100 scene: at its start, and 16 control steps into its chunk."""
    from spacedex.data.goals import measure_goal
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    val = SEED_SETS["val-100"]
    spec = trial_spec(val.split, val.base, 0)
    env = TieredShelfGraspEnv(SimConfig(image_size=64, render_depth=False))
    try:
        obs, _ = env.reset(seed=spec.scene_seed, options=spec.reset_options())
        goal = measure_goal(env, 1, 64)
        first = {**obs, "view": 1, "goal": goal}
        for action in shipped.predict_chunk(first, seed=0)[:16]:
            obs = env.step(action)[0]
        later = {**obs, "view": 1, "goal": goal}
    finally:
        env.close()
    return [first, later]


def test_fast_chunk_matches_the_previous_implementation(shipped, scene_obs) -> None:
    from spacedex.policy.inputs import prepare_observation

    for obs in scene_obs:
        batch, _ = prepare_observation(obs, shipped.cfg)
        for seed in (0, 1):
            old = shipped.sample_actions(batch, torch.Generator().manual_seed(seed), fast=False)
            new = shipped.sample_actions(batch, torch.Generator().manual_seed(seed))
            assert torch.equal(old, new)
            a = shipped.predict_chunk(obs, seed=seed, fast=False)
            b = shipped.predict_chunk(obs, seed=seed)
            assert a.shape == b.shape == (shipped.cfg.horizon, 22)
            assert np.array_equal(a, b)
    assert not shipped.training


def test_closed_form_decode_matches_minks_program(shipped, scene_obs) -> None:
    from spacedex.policy.inputs import prepare_observation

    frame = shipped._frame()
    rng = np.random.default_rng(0)
    before = frame._fast.fallbacks
    for obs in scene_obs:
        batch, _ = prepare_observation(obs, shipped.cfg)
        rows = shipped.sample_actions(batch, torch.Generator().manual_seed(0))[0].numpy()
        proprio = batch["proprio"][0, -1].numpy().astype(np.float64)
        origin = batch["goal"][0, -1, :3].double().numpy()
        # As sampled, from a displaced arm, and from one at its joint limits (the fallback).
        displaced = proprio.copy()
        displaced[:7] += rng.normal(0.0, 0.3, 7)
        limits = proprio.copy()
        limits[:7] = frame._fast.upper - 1e-3
        for p in (proprio, displaced, limits):
            ref = frame.decode(rows, p, origin, reference=True)
            got = frame.decode(rows, p, origin)
            assert np.abs(ref.astype(np.float64) - got).max() <= DECODE_ATOL
    assert frame._fast.fallbacks > before  # the joint-limit case took the QP branch


def test_ddim_update_is_diffusers_step() -> None:
    g = torch.Generator().manual_seed(0)
    x, out = torch.randn(2, 8, 5, generator=g), torch.randn(2, 8, 5, generator=g)
    for prediction, clip in (("sample", True), ("epsilon", False), ("v_prediction", True)):
        sched = DDIMScheduler(
            num_train_timesteps=50,
            beta_schedule="squaredcos_cap_v2",
            clip_sample=clip,
            prediction_type=prediction,
            timestep_spacing="trailing",
        )
        ref = DDIMScheduler.from_config(sched.config)
        ref.set_timesteps(6)
        coeffs = ddim_coefficients(sched, 6)
        assert [c[0] for c in coeffs] == ref.timesteps.tolist()
        for (_, *c), t in zip(coeffs, ref.timesteps, strict=True):
            want = ref.step(out, t, x).prev_sample
            got = ddim_update(out, x, *c, prediction, 1.0 if clip else None)
            assert torch.equal(want, got)


@pytest.mark.parametrize("kw", [{}, {"arm_hand_separation": False}])
def test_fast_sampling_matches_on_tiny_policies(kw) -> None:
    policy = make_tiny_policy(**kw).eval()
    batch = make_batch(policy.cfg)  # batch > 1: the modulation outside the layer norm
    for cache in (True, False):
        old = policy.sample_actions(batch, torch.Generator().manual_seed(3), fast=False)
        new = policy.sample_actions(batch, torch.Generator().manual_seed(3), cache_kv=cache)
        assert torch.equal(old, new)
    one = policy.predict_chunk(make_obs(policy.cfg), seed=1)
    assert np.array_equal(one, policy.predict_chunk(make_obs(policy.cfg), seed=1, fast=False))


def test_fused_weights_are_rebuilt_after_the_session() -> None:
    a, b = torch.nn.Linear(4, 3), torch.nn.Linear(4, 2)
    x = torch.randn(5, 4)
    with fused.session():
        first = fused.linear(x, a, b)
    with torch.no_grad():
        a.weight.add_(1.0)  # a training step between two chunks
    with fused.session():
        again = fused.linear(x, a, b)
    assert torch.allclose(again, torch.cat([a(x), b(x)], -1))
    assert not torch.allclose(first, again)


def test_a_lower_initial_noise_scale_narrows_the_chunks_it_samples(shipped, scene_obs) -> None:
    """init_noise_scale (run time) scales the DDIM start: at 1 the chunk is the default's bit
    for bit; below 1 chunks from different seeds lie closer together; at 0 every seed gives
    the same chunk."""
    from spacedex.errors import ConfigError

    obs = scene_obs[0]

    def spread(scale: float) -> float:
        policy = load_policy(SHIPPED_CHECKPOINT, init_noise_scale=scale)
        chunks = np.stack([policy.predict_chunk(obs, seed=k) for k in range(4)])
        if scale == 1.0:
            np.testing.assert_array_equal(chunks[0], shipped.predict_chunk(obs, seed=0))
        return float(chunks.std(axis=0).mean())

    full, half, none = spread(1.0), spread(0.5), spread(0.0)
    assert none < 1e-6 < half < 0.7 * full
    with pytest.raises(ConfigError, match="init_noise_scale"):
        load_policy(SHIPPED_CHECKPOINT, init_noise_scale=1.5)
