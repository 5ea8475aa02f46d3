"""The privileged state-based reference policy: it reads the goal from the simulator, fits the
demonstrated chunks, round-trips through its checkpoint, loads through --policy and refuses
misuse with clear errors."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
import torch

from spacedex.errors import InputError
from spacedex.evaluation.policies import load_eval_policy, policy_config
from spacedex.expert.collect import start_first_subtask
from spacedex.perception.goal import GOAL_DIM
from spacedex.policy.site_frame import SITE_STEP_DIM, SiteFrame
from spacedex.policy.state import (
    HAND_DIM,
    TARGET_DIM,
    StatePolicy,
    StatePolicyConfig,
    depth_target,
    hand_features,
    main,
    target_state,
    train_state_policy,
    training_arrays,
)


def test_target_state_is_the_goal_on_its_layer(env) -> None:
    start_first_subtask(env, 0, "train")
    u = env.unwrapped
    s = target_state(env)
    assert s.shape == (TARGET_DIM,) and s.dtype == np.float32
    np.testing.assert_allclose(s[:3], u.data.xipos[u.world.object_body_ids[u.goal_index]], 1e-6)
    board, ceiling = s[6], s[7]
    assert board < s[2] < ceiling  # the centre rests between its board and the one above
    assert s[-4:].sum() == 1.0  # one category
    # A different goal in the same scene gives a different state.
    others = [o.name for o in u.world.scene.objects if o.name != u.goal]
    if others:
        u.set_goal(others[0])
        assert not np.allclose(target_state(env)[:3], s[:3])


def test_fits_the_demos_and_round_trips(demos, tmp_path, env) -> None:
    cfg = StatePolicyConfig(hidden=64, layers=2)
    x, y = training_arrays(demos, cfg, include_failures=True)
    assert x.shape[1] == TARGET_DIM + 22 + 5 and y.shape == (len(x), 32 * 22)
    with pytest.raises(InputError, match="no successful demonstration"):
        training_arrays(demos, cfg)
    summary = train_state_policy(
        demos, tmp_path / "sp", steps=300, batch_size=16, cfg=cfg, include_failures=True,
        progress=False,
    )  # fmt: skip
    assert summary["frames"] == len(x)
    assert summary["final_loss"] < 0.2 * summary["first_loss"]
    policy = load_eval_policy(str(tmp_path / "sp"))
    assert isinstance(policy, StatePolicy) and policy.cfg == cfg
    assert policy_config(str(tmp_path / "sp")) is None
    # The fitted chunk beats holding still on the training frames.
    with torch.no_grad():
        pred = policy(torch.from_numpy(x)).reshape(len(x), -1).numpy()
    assert np.abs(pred - y).mean() < 0.5 * np.abs(y).mean()
    # Closed-loop interface: the goal from the env, a chunk of absolute joint targets.
    start_first_subtask(env, 0, "train")
    obs = env.unwrapped.observe()
    policy.reset(env)
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (32, 22) and np.isfinite(chunk).all()
    again = StatePolicy.from_pretrained(tmp_path / "sp")
    again.reset(env)
    np.testing.assert_allclose(again.predict_chunk(obs), chunk, atol=1e-6)


def test_a_killed_run_resumes_to_the_same_weights(demos, tmp_path, monkeypatch) -> None:
    import spacedex.policy.state as state_mod

    cfg = StatePolicyConfig(hidden=32, layers=1)
    kw = dict(steps=7, batch_size=8, cfg=cfg, include_failures=True, progress=False)
    monkeypatch.setattr(state_mod, "RESUME_EVERY", 2)
    whole = train_state_policy(demos, tmp_path / "a", **kw)
    assert not (tmp_path / ".a.train-state").exists()  # removed once the checkpoint is written
    step, calls = torch.optim.AdamW.step, []

    def killed_at_the_sixth_step(self, *a, **k):
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.AdamW, "step", killed_at_the_sixth_step)
    with pytest.raises(KeyboardInterrupt):
        train_state_policy(demos, tmp_path / "b", **kw)
    monkeypatch.setattr(torch.optim.AdamW, "step", step)
    assert (
        not (tmp_path / "b").exists()
        and (tmp_path / ".b.train-state" / "resume.safetensors").is_file()
    )

    def no_rebuild(*a, **k):  # the scene arrays come from the cache
        raise AssertionError("scenes rebuilt on resume")

    rebuild = state_mod._episode_arrays
    monkeypatch.setattr(state_mod, "_episode_arrays", no_rebuild)
    resumed = train_state_policy(demos, tmp_path / "b", **kw)
    monkeypatch.setattr(state_mod, "_episode_arrays", rebuild)
    assert resumed["resumed_at_step"] == 4 and resumed["final_loss"] == whole["final_loss"]
    a, b = StatePolicy.from_pretrained(tmp_path / "a"), StatePolicy.from_pretrained(tmp_path / "b")
    for k, v in a.state_dict().items():
        torch.testing.assert_close(b.state_dict()[k], v, rtol=0, atol=0)
    # Other settings on the same output are refused, naming the saved ones.
    monkeypatch.setattr(torch.optim.AdamW, "step", killed_at_the_sixth_step)
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        train_state_policy(demos, tmp_path / "c", **kw)
    monkeypatch.setattr(torch.optim.AdamW, "step", step)
    with pytest.raises(InputError, match="holds a run with other settings"):
        train_state_policy(demos, tmp_path / "c", **{**kw, "lr": 3e-4})


def test_misuse_is_refused(demos, tmp_path, capsys) -> None:
    policy = StatePolicy(StatePolicyConfig(hidden=8, layers=1))
    with pytest.raises(InputError, match="before predict_chunk"):
        policy.predict_chunk({"proprio": np.zeros(22), "tactile": np.zeros(5)})
    with pytest.raises(InputError, match="simulator env"):
        policy.reset(object())
    policy.save_pretrained(tmp_path / "p")
    with pytest.raises(InputError, match="takes none"):
        load_eval_policy(str(tmp_path / "p"), {"num_inference_steps": 2})
    assert main(["--data", str(demos), "--out", str(tmp_path / "q"), "--steps", "2"]) == 2
    assert "no successful demonstration" in capsys.readouterr().err
    assert main(["--data", str(demos), "--out", str(tmp_path / "q"), "--hidden", "0"]) == 2
    assert "hidden=0" in capsys.readouterr().err
    assert not (tmp_path / "q").exists()


def test_hand_features_are_the_grasp_site_seen_live(env, demos, tmp_path) -> None:
    start_first_subtask(env, 0, "train")
    u = env.unwrapped
    env.step(u.observe()["proprio"] + 0.05)  # anywhere but home
    proprio = u.data.qpos[u.world.robot.qpos]  # the observed joints carry sensor noise
    centre = target_state(env)[:3]
    f = hand_features(SiteFrame(u.cfg), proprio, centre)[0]
    site = u.world.robot.grasp_site
    live = copy.deepcopy(u.data)
    mujoco.mj_kinematics(u.model, live)  # after mj_step, xpos lags qpos by one substep
    np.testing.assert_allclose(f[:3], live.site_xpos[site], atol=1e-5)
    rot = live.site_xmat[site].reshape(3, 3)
    np.testing.assert_allclose(rot @ f[3:] + f[:3], centre, atol=1e-5)
    # A hand-relative policy has the extra inputs, and fits and loads like the plain one.
    cfg = StatePolicyConfig(hidden=32, layers=1, hand_relative=True)
    x, _ = training_arrays(demos, cfg, include_failures=True)
    assert x.shape[1] == cfg.in_dim == TARGET_DIM + 27 + HAND_DIM
    train_state_policy(demos, tmp_path / "h", steps=5, cfg=cfg, include_failures=True,
                       progress=False)  # fmt: skip
    policy = StatePolicy.from_pretrained(tmp_path / "h")
    policy.reset(env)
    assert policy.predict_chunk(u.observe()).shape == (32, 22)


def test_site_frame_policy_fits_saves_and_loads(env, demos, tmp_path) -> None:
    """A "site" policy's labels are the demo's grasp-site poses from the target (the frame's
    own round trip: tests/policy/test_site_frame.py); it trains, saves, loads and returns
    joint targets."""
    cfg = StatePolicyConfig(hidden=32, layers=1, action_frame="site", n_action_steps=4)
    x, y = training_arrays(demos, cfg, include_failures=True)
    assert y.shape == (len(x), 32 * SITE_STEP_DIM)
    start_first_subtask(env, 0, "train")
    u = env.unwrapped
    centre = target_state(env)[:3]
    rows = y[5].reshape(32, SITE_STEP_DIM)
    pos, _ = SiteFrame(u.cfg).poses(u.observe()["proprio"])  # at the first frame's joints
    assert np.linalg.norm(rows[0, :3] - (pos - centre)) < 0.05  # a step's reach from there
    train_state_policy(demos, tmp_path / "s", steps=5, cfg=cfg, include_failures=True,
                       progress=False)  # fmt: skip
    again = StatePolicy.from_pretrained(tmp_path / "s")
    assert again.cfg.action_frame == "site"
    again.reset(env)
    chunk = again.predict_chunk(u.observe())
    assert chunk.shape == (32, 22) and np.isfinite(chunk).all()
    with pytest.raises(ValueError, match="action_frame='ee'"):
        StatePolicyConfig(action_frame="ee")


def test_depth_point_lies_on_the_goals_visible_side(env, demos, tmp_path) -> None:
    """The head camera's depth and the goal's mask place it within its own size of its centre,
    on the side facing the cameras; a depth-point policy has 3 goal inputs and runs."""
    for seed in (0, 1):
        start_first_subtask(env, seed, "train")
        s, p = target_state(env), depth_target(env)
        half = np.array([s[3], s[4], s[5] / 2])
        assert np.all(np.abs(p - s[:3]) <= half + 0.01)
        assert p[0] < s[:3][0]  # the cameras stand in front of the shelf (-x)
    cfg = StatePolicyConfig(hidden=16, layers=1, target_inputs="depth_point", hand_relative=True,
                            action_frame="site")  # fmt: skip
    x, _ = training_arrays(demos, cfg, include_failures=True)
    assert x.shape[1] == cfg.in_dim == 3 + 27 + HAND_DIM
    train_state_policy(demos, tmp_path / "d", steps=3, cfg=cfg, include_failures=True,
                       progress=False)  # fmt: skip
    policy = StatePolicy.from_pretrained(tmp_path / "d")
    policy.reset(env)
    assert policy.predict_chunk(env.unwrapped.observe()).shape == (32, 22)
    perceived = StatePolicyConfig(hidden=16, layers=1, target_inputs="perceived")
    x, _ = training_arrays(demos, perceived, include_failures=True)
    assert x.shape[1] == perceived.in_dim == GOAL_DIM + 27
    with pytest.raises(ValueError, match="target_inputs='mask'"):
        StatePolicyConfig(target_inputs="mask")
