"""Goal-vector policies: the goal measured on rebuilt scenes and cached, each sample told its
episode's goal, site rows from the goal point, and a tiny model that trains and acts."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from policy_helpers import make_obs, make_tiny_policy

from spacedex.data import goals as G
from spacedex.data.reader import DatasetReader
from spacedex.data.schema import CATEGORIES
from spacedex.data.sequence import SequenceDataset
from spacedex.data.stats import goal_stats
from spacedex.errors import InputError
from spacedex.expert.collect import start_first_subtask
from spacedex.perception.goal import GOAL_DIM
from spacedex.policy.site_frame import SiteFrame
from spacedex.policy.state import perceived_goal, target_state


def test_the_perceived_goal_sits_on_its_board(env) -> None:
    """Depth and mask alone: the point within the goal's size of its centre, the visible
    bottom on its board, the top below its height over the board, the category right."""
    for seed in (0, 1, 2):
        start_first_subtask(env, seed, "train")
        s, g = target_state(env), perceived_goal(env)
        half = np.array([s[3], s[4], s[5] / 2])
        assert np.all(np.abs(g[:3] - s[:3]) <= half + 0.01)
        board, height = s[6], s[5]
        assert abs(g[6] - board) < 0.03 and board < g[5] <= board + height + 0.01
        assert 0 < g[4] <= s[4] + 0.01  # half width, visible part only
        np.testing.assert_array_equal(g[7:], s[-len(CATEGORIES) :])
    with pytest.raises(InputError, match="unknown head view"):
        env.unwrapped.head_camera("back")


def test_the_shelf_fields_are_the_bay_the_goal_stands_in(env) -> None:
    """Told the scene's shelf, the goal vector names the board under the goal (plus the lip
    the hand enters over), the board above it and a bay that holds the goal's centre."""
    from spacedex.sim.shelf import get_variant

    for seed in (0, 1, 2):
        start_first_subtask(env, seed, "train")
        u = env.unwrapped
        goal = u.world.scene.objects[u.goal_index]
        layer = u.world.shelf.layer(goal.layer)
        lip = get_variant(u.world.scene.shelf_variant).lip_height
        g = G.measure_goal(env, None, 64, shelf=True)
        np.testing.assert_array_equal(g[:GOAL_DIM], G.measure_goal(env, None, 64))
        floor, ceiling, y_min, y_max = g[GOAL_DIM:]
        assert floor == pytest.approx(layer.board_top_z + lip)
        assert ceiling == pytest.approx(layer.ceiling_bottom_z)
        assert y_min < target_state(env)[1] < y_max


def test_a_goal_shelf_policy_needs_the_longer_goal() -> None:
    from spacedex.errors import ConfigError
    from spacedex.policy.config import PolicyConfig

    policy = make_tiny_policy(goal_vector=True, goal_shelf=True, action_frame="site")
    obs = make_obs(policy.cfg)
    assert obs["goal"].shape == (GOAL_DIM + 4,) == (policy.cfg.goal_dim,)
    assert policy.predict_chunk(obs, seed=0).shape == (8, 22)
    with pytest.raises(InputError, match=r"observation\['goal'\] has shape \(11,\)"):
        policy.predict_chunk({**obs, "goal": obs["goal"][:GOAL_DIM]}, seed=0)
    with pytest.raises(ConfigError, match="goal_shelf=true needs goal_vector=true"):
        PolicyConfig(goal_vector=False, goal_shelf=True)


def test_episode_goals_are_measured_once_per_episode_and_view(demos, monkeypatch) -> None:
    reader = DatasetReader(demos)
    episodes, views = np.array([0, 1]), np.array([1, 1])
    first = G.episode_goals(reader, episodes, views)
    assert first.shape == (2, GOAL_DIM) and (demos / G.GOALS_NAME).is_file()

    def no_rebuild():
        raise AssertionError("rebuilt a scene that was cached")

    monkeypatch.setattr(G, "_rebuild_env", no_rebuild)
    np.testing.assert_array_equal(G.episode_goals(reader, episodes, views), first)
    with pytest.raises(AssertionError, match="rebuilt"):
        G.episode_goals(reader, np.array([0]), np.array([2]))  # another view: measured anew
    with pytest.raises(AssertionError, match="rebuilt"):
        G.episode_goals(reader, episodes, views, shelf=True)  # a longer vector: measured anew


def test_a_dagger_corrections_goal_is_measured_when_its_subtask_began(
    demos, tmp_path, monkeypatch
) -> None:
    """A takeover starts where its policy failed, often with the hand over the goal: its goal
    vector is the one that policy was told, from the rebuilt first frame and the goal's rendered
    mask there, not from the takeover's own first mask (here hidden)."""
    import shutil

    shutil.copytree(demos, tmp_path / "d")
    (tmp_path / "d" / G.GOALS_NAME).unlink(missing_ok=True)  # measured anew
    reader = DatasetReader(tmp_path / "d")
    take = {"step": 9, "policy_failure": "timeout", "policy_steps": 12}
    reader.episodes[1] = {**reader.episodes[1], "takeover": take}
    size = reader.image_size
    monkeypatch.setattr(
        reader, "read", lambda key, rows, episode=None: np.zeros((size, size), bool)
    )
    with pytest.raises(InputError, match="mask is empty"):  # a demo is measured on its own mask
        G.episode_goals(reader, np.array([0]), np.array([1]))
    goal = G.episode_goals(reader, np.array([1]), np.array([1]))[0]
    env = G._rebuild_env()
    try:
        G.rebuild_first_frame(env, reader, 1)
        np.testing.assert_array_equal(goal, G.measure_goal(env, 1, size).astype(np.float32))
    finally:
        env.close()
    cached = json.loads((tmp_path / "d" / G.GOALS_NAME).read_text())["goals"]
    assert [k for k in cached if "/start" in k] == [f"1/1/{reader.episodes[1]['seed']}/start"]


def test_perceived_goals_are_the_agents_measurement_and_cached_apart(demos, monkeypatch) -> None:
    reader = DatasetReader(demos)
    episodes, views = np.array([0, 1]), np.array([1, 1])
    exact = G.episode_goals(reader, episodes, views)
    seen = G.episode_goals(reader, episodes, views, inputs="perceived")
    assert seen.shape == exact.shape and np.isfinite(seen).all()
    assert not np.array_equal(seen, exact)  # sensor noise and another mask
    # The same object: the category, and the point within a few centimetres.
    np.testing.assert_array_equal(seen[:, -len(CATEGORIES) :], exact[:, -len(CATEGORIES) :])
    assert np.abs(seen[:, :3] - exact[:, :3]).max() < 0.05
    cached = json.loads((demos / G.GOALS_NAME).read_text())["goals"]
    assert {k.endswith("/perceived") for k in cached} == {True, False}
    monkeypatch.setattr(G, "_rebuild_env", lambda: pytest.fail("rebuilt a cached scene"))
    np.testing.assert_array_equal(
        G.episode_goals(reader, episodes, views, inputs="perceived"), seen
    )
    with pytest.raises(InputError, match="goal inputs 'learned'"):
        G.episode_goals(reader, episodes, views, inputs="learned")
    with pytest.raises(InputError, match="no shelf fields"):
        G.episode_goals(reader, episodes, views, shelf=True, inputs="perceived")


def test_samples_carry_their_episodes_goal_and_stats_use_its_point(demos) -> None:
    ds = SequenceDataset(demos, horizon=8, include_failures=True)
    goals = G.episode_goals(ds.reader, ds.episode_ids, ds.views)
    with pytest.raises(InputError, match="one row per kept episode"):
        ds.set_goals(goals[:1])
    ds.set_goals(goals)
    last = ds.episode_samples(1)[-1]
    np.testing.assert_array_equal(ds[last]["goal"].numpy(), goals[1:2])
    stats = goal_stats(ds.reader, ds.episode_ids, goals, horizon=8)
    assert {"goal.min", "goal.max", "action_goal_site.min"} <= set(stats)
    # Site rows from the goal point: the first row of episode 0's first window, by hand.
    low = ds.reader.low_dim
    pos, _ = SiteFrame().poses(low["action"][0])
    want = pos - goals[0, :3]
    lo, hi = stats["action_goal_site.min"][:3].numpy(), stats["action_goal_site.max"][:3].numpy()
    assert np.all(want >= lo - 1e-5) and np.all(want <= hi + 1e-5)


def test_a_goal_vector_policy_needs_its_goal_and_moves_with_it() -> None:
    policy = make_tiny_policy(goal_vector=True, action_frame="site")
    obs = make_obs(policy.cfg)
    chunk = policy.predict_chunk(obs, seed=0)
    assert chunk.shape == (8, 22) and np.isfinite(chunk).all()
    with pytest.raises(InputError, match="'goal'"):
        policy.predict_chunk({k: v for k, v in obs.items() if k != "goal"}, seed=0)
    # The chunk it learns is the demo's site path from the goal point: shift the point, and
    # every target position shifts the other way.
    b = {k: torch.as_tensor(v)[None, None] for k, v in obs.items() if k != "view"}
    b["action"] = torch.as_tensor(obs["proprio"])[None, None].repeat(1, 8, 1)
    b["proprio"] = b["proprio"]
    moved = {**b, "goal": b["goal"] + torch.tensor([0.1, -0.2, 0.05] + [0.0] * 8)}
    d = policy.target_chunk(moved) - policy.target_chunk(b)
    np.testing.assert_allclose(d[..., :3].numpy(), np.broadcast_to([-0.1, 0.2, -0.05], (1, 8, 3)),
                               atol=1e-5)  # fmt: skip
    assert torch.count_nonzero(d[..., 3:]) == 0


def test_training_measures_the_goals_and_saves_a_policy_that_acts(demos, tmp_path) -> None:
    from spacedex.config import parse_overrides
    from spacedex.policy import load_policy
    from spacedex.train import build_config, train

    sizes = dict(image_size=28, vision_width=32, vision_layers=1, vision_heads=2, mask_channels=8,
                 d_model=32, xattn_heads=2, dit_layers=1, dit_heads=2, wrist_layers=1, horizon=8,
                 n_action_steps=4, num_inference_steps=2, goal_vector="true",
                 action_frame="site", include_failures="true", adaln_lowdim="true",
                 goal_shelf="true")  # fmt: skip
    sets = [f"policy.{k}={v}" for k, v in sizes.items()] + ["batch_size=4", "num_threads=1"]
    cfg = build_config("cpu", parse_overrides(sets), max_steps=2)
    train(cfg, demos, tmp_path / "run", progress=False)
    policy = load_policy(tmp_path / "run")
    assert policy.cfg.goal_vector and (demos / "goal_vectors.json").is_file()
    assert policy.cfg.goal_dim == GOAL_DIM + 4
    assert policy.predict_chunk(make_obs(policy.cfg), seed=1).shape == (8, 22)


def test_demo_style_rollouts_tell_the_policy_its_goal(env) -> None:
    """``dagger.rollout`` measures the goal once, on the view it runs the policy on."""
    from spacedex.expert.dagger import rollout

    policy = make_tiny_policy(goal_vector=True, action_frame="site")
    seen = []
    inner = policy.predict_chunk

    def spy(obs, seed=None):
        seen.append(obs["goal"])
        return inner(obs, seed=seed)

    policy.predict_chunk = spy
    record, _ = rollout(env, policy, 0, "train", max_steps=6)
    assert record["policy_steps"] == 6 and len(seen) == 2
    np.testing.assert_array_equal(seen[0], seen[1])
    start_first_subtask(env, 0, "train")
    assert np.linalg.norm(seen[0][:3] - target_state(env)[:3]) < 0.06


def test_a_killed_goal_measurement_keeps_what_it_measured(demos, monkeypatch, tmp_path) -> None:
    import shutil

    data = tmp_path / "copy"
    shutil.copytree(demos, data)
    (data / G.GOALS_NAME).unlink(missing_ok=True)
    monkeypatch.setattr(G, "SAVE_EVERY", 1)
    real, calls = G.measure_goal, []

    def dies_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(G, "measure_goal", dies_second)
    with pytest.raises(KeyboardInterrupt):
        G.episode_goals(data, np.array([0, 1]), np.array([1, 1]))
    assert len(json.loads((data / G.GOALS_NAME).read_text())["goals"]) == 1
    monkeypatch.setattr(G, "measure_goal", real)
    assert G.episode_goals(data, np.array([0, 1]), np.array([1, 1])).shape == (2, GOAL_DIM)
