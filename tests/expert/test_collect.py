"""spacedex collect: resume gives the same dataset as a straight run, failures are flagged or
left out, bad arguments and changed settings are refused, one JSON summary line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dataset_checks import same_dataset
from spacedex.data import DatasetReader, SequenceDataset
from spacedex.errors import InputError
from spacedex.expert import collect as C
from spacedex.io import read_jsonl
from spacedex.provenance import read_provenance

# Tiny settings: the expert rarely finishes in 15 steps, so failures are kept to get frames.
TINY = {"resolution": 32, "max_steps": 15, "keep_failures": True, "recovery_fraction": 0.5}


def _cfg(out: Path, episodes: int, **kw) -> C.CollectConfig:
    return C.CollectConfig(out=out, episodes=episodes, **{**TINY, **kw})


def test_resumed_collection_equals_a_straight_run(tmp_path) -> None:
    first = C.collect(_cfg(tmp_path / "a", 2), progress=False)
    assert first["episodes_written"] == 2 and first["attempts"] == 2
    resumed = C.collect(_cfg(tmp_path / "a", 4), progress=False)
    straight = C.collect(_cfg(tmp_path / "b", 4), progress=False)
    assert resumed["attempts_this_run"] == 2 and resumed["attempts"] == 4
    assert straight["episodes_written"] == resumed["episodes_written"] == 4
    same_dataset(tmp_path / "a", tmp_path / "b")
    # Seeds in order, each once; a re-run with the same target does nothing.
    assert [m["seed"] for m in DatasetReader(tmp_path / "a").episodes] == [0, 1, 2, 3]
    again = C.collect(_cfg(tmp_path / "a", 4), progress=False)
    assert again["attempts_this_run"] == 0 and again["episodes_written"] == 4
    assert [r["workers"] for r in read_provenance(tmp_path / "a")] == [1, 1, 1]  # one per start
    # Kept failures are flagged and left out of training by default.
    r = DatasetReader(tmp_path / "a")
    failed = [i for i, m in enumerate(r.episodes) if not m["success"]]
    assert failed and all(r.episodes[i]["failure"] for i in failed)
    if len(failed) == r.n_episodes:
        with pytest.raises(InputError, match="no episode"):
            SequenceDataset(r, horizon=4)
    assert len(SequenceDataset(r, horizon=4, include_failures=True)) == r.n_frames
    # Perturbed seeds carry the flag and step, or nothing when the phase was never reached.
    for m in r.episodes:
        assert (m["perturbation"] is None) == (m["perturbation_step"] is None)


def test_failures_are_counted_but_not_stored(tmp_path, capsys) -> None:
    rc = C.main([
        "--out", str(tmp_path / "d"), "--episodes", "1", "--seeds", "0:2",
        "--max-steps", "5", "--image-size", "32", "--no-progress",
    ])  # fmt: skip
    out = capsys.readouterr()
    lines = out.out.strip().splitlines()
    assert len(lines) == 1  # one JSON line
    summary = json.loads(lines[0])
    assert rc == 1 and not summary["complete"] and "widen --seeds" in out.err
    assert summary["attempts"] == 2 and summary["successes"] == 0
    assert summary["episodes_written"] == 0 and summary["success_rate"] == 0.0
    assert sum(v["attempts"] for v in summary["by_category"].values()) == 2
    assert sum(v["attempts"] for v in summary["by_layer"].values()) == 2
    assert {"wall_s", "frames", "recovery_episodes"} <= set(summary)
    log = read_jsonl(tmp_path / "d" / C.LOG_NAME)
    assert [r["seed"] for r in log] == [0, 1] and not any(r["stored"] for r in log)
    assert DatasetReader(tmp_path / "d").n_episodes == 0


def test_bad_arguments_and_changed_settings_are_refused(tmp_path, capsys) -> None:
    for argv, msg in [
        (["--episodes", "0"], "--episodes 0"),
        (["--episodes", "1", "--split", "test"], "--split 'test'"),
        (["--episodes", "1", "--recovery-fraction", "2"], "--recovery-fraction"),
        (["--episodes", "1", "--resolution", "8"], "--resolution 8"),
        (["--episodes", "1", "--workers", "0"], "--workers 0"),
        (["--episodes", "1", "--seeds", "5:2"], "--seeds"),
        (["--episodes", "1", "--action-noise", "-0.1"], "--action-noise -0.1"),
        (["--episodes", "1", "--cleared-fraction", "1.5"], "--cleared-fraction 1.5"),
        (["--episodes", "1", "--entry-rise", "0.5"], "--entry-rise 0.5"),
        (["--episodes", "1", "--removed-fraction", "-1"], "--removed-fraction -1"),
        (["--episodes", "1", "--removed-from-seed", "-2"], "--removed-from-seed -2"),
        (["--episodes", "1", "--expert-set", "alongg=0.01"], "unknown key 'alongg'; valid keys: ["),
        (
            ["--episodes", "1", "--expert-set", "along=far"],
            "along='far' has type str; expected float",
        ),
        (["--episodes", "1", "--expert-set", "entry_rise=0.01"], "use --entry-rise"),
        (["--episodes", "1", "--sim-set", "shelf_paint=purple"], "shelf_paint='purple'"),
        (["--episodes", "1", "--sim-set", "image_size=64"], "collect sets these itself"),
    ]:
        assert C.main(["--out", str(tmp_path / "x"), *argv]) == 2
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err
    C.collect(_cfg(tmp_path / "d", 1, max_steps=5), progress=False)
    with pytest.raises(InputError, match="max_steps: 5 stored, 6 asked"):
        C.collect(_cfg(tmp_path / "d", 2, max_steps=6), progress=False)
    with pytest.raises(InputError, match="image_size=32"):
        C.collect(_cfg(tmp_path / "d", 2, max_steps=5, resolution=48), progress=False)
    with pytest.raises(InputError, match="action_noise: 0.0 stored, 0.01 asked"):
        C.collect(_cfg(tmp_path / "d", 2, max_steps=5, action_noise=0.01), progress=False)
    with pytest.raises(InputError, match="entry_rise: 0.0 stored, 0.03 asked"):
        C.collect(_cfg(tmp_path / "d", 2, max_steps=5, entry_rise=0.03), progress=False)
    with pytest.raises(InputError, match=r"expert_overrides: \{\} stored, \{'along': 0.01\} asked"):
        C.collect(_cfg(tmp_path / "d", 2, max_steps=5, expert_overrides={"along": 0.01}), progress=False)  # fmt: skip
    with pytest.raises(InputError, match=r"sim_overrides: \{\} stored, \{'shelf_paint': 'random'\} asked"):  # fmt: skip
        C.collect(_cfg(tmp_path / "d", 2, max_steps=5, sim_overrides={"shelf_paint": "random"}), progress=False)  # fmt: skip
    # The simulator of the attempts is the one asked for.
    assert C._env(32, 12, {"shelf_paint": "random"}).unwrapped.cfg.shelf_paint == "random"
    assert C._env(32, 12).unwrapped.cfg.shelf_paint == "variant"


def test_expert_overrides_move_the_planned_grasp(tmp_path) -> None:
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    env = TieredShelfGraspEnv(SimConfig(image_size=16, render_depth=False))
    try:
        env.reset(seed=0, options={"split": "train"})
        grasp = {}
        for along in (-0.015, 0.01):
            expert = C.make_expert(0, None, 0.0, {"along": along})
            assert expert.cfg.along == along and expert.cfg.entry_rise == 0.0
            grasp[along] = expert.plan(env.unwrapped).waypoints[-1][1]
    finally:
        env.close()
    # The fingers point into the shelf (+x): a larger ``along`` grasps that much shallower.
    assert grasp[-0.015][0] - grasp[0.01][0] == pytest.approx(0.025, abs=1e-9)
    assert C.expert_config(0.0, {"glide_back": [0.0]}).glide_back == (0.0,)  # JSON list -> tuple


def test_blocker_along_moves_only_the_blockers_grasp() -> None:
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    env = TieredShelfGraspEnv(SimConfig(image_size=16, render_depth=False))
    try:
        env.reset(seed=BLOCKED_SEEDS[0], options={"split": "train"})
        u = env.unwrapped
        blocker, target = u.world.scene.subtasks[0], u.world.scene.subtasks[-1]
        assert blocker != target
        grasps = {}
        moved = {"along": {"blocker_along": 0.01}, "gap": {"blocker_palm_gap": 0.0}}
        for name, overrides in {"none": {}, **moved}.items():
            expert = C.make_expert(0, None, 0.0, overrides)
            for goal in (blocker, target):
                u.set_goal(goal)
                grasps[goal, name] = expert.plan(u).waypoints[-1][1]
            u.set_goal(blocker)
            side = -1 if expert.plan(u).family == "side" else 1
    finally:
        env.close()
    shift = grasps[blocker, "none"] - grasps[blocker, "along"]
    np.testing.assert_allclose(shift, [0.025, 0.0, 0.0], atol=1e-9)
    # A larger palm gap keeps the palm further out on the blocker's grasp side: 8 mm here.
    shift = grasps[blocker, "gap"] - grasps[blocker, "none"]
    np.testing.assert_allclose(shift, [0.0, side * 0.008, 0.0], atol=1e-9)
    for name in moved:
        np.testing.assert_array_equal(grasps[target, "none"], grasps[target, name])
    with pytest.raises(InputError, match="blocker_along='x' has type str; expected float or None"):
        C.expert_config(0.0, {"blocker_along": "x"})


# Train seeds 2 and 4 are blocked: a rigid blocker in 2, a deformable one (flex shell) in 4.
BLOCKED_SEEDS = (2, 4)


@pytest.mark.parametrize("seed", BLOCKED_SEEDS)
def test_a_cleared_start_has_the_blockers_where_the_agent_drops_them(seed) -> None:
    from spacedex.agent import AgentConfig

    env = C._env(32, 12)
    u = env.unwrapped
    C.start_first_subtask(env, seed, "train")
    blockers = u.world.scene.subtasks[:-1]
    assert blockers and u.goal != u.world.scene.objects[0].name  # plain: a blocker first
    ids = [u.world.object_body_ids[u.world.object_bodies.index(b)] for b in blockers]
    target_before = u.data.xipos[u.world.object_body_ids[0]].copy()
    obs = C.start_first_subtask(env, seed, "train", cleared=True)
    assert u.goal_index == 0  # the target
    np.testing.assert_allclose(u.data.xipos[u.world.object_body_ids[0]], target_before, atol=1e-4)
    release = np.asarray(AgentConfig().aside_release)
    lowest_board = float(np.min(u._board_top))
    for i in ids:
        pos = u.data.xipos[i]
        assert abs(pos[0] - release[0]) < 0.05 and abs(abs(pos[1]) - abs(release[1])) < 0.05
        assert pos[2] < lowest_board  # dropped off the shelf, at rest below its boards
    assert obs["head_mask"].any()  # the target's mask
    # Removed blockers lying off the shelf do not count as knocked off.
    _, _, term, _, info = env.step(np.asarray(obs["proprio"], np.float64))
    assert not term and info["failure"] is None
    again = u.data.qpos.copy()
    C.start_first_subtask(env, seed, "train", cleared=True)
    env.step(np.asarray(obs["proprio"], np.float64))
    np.testing.assert_array_equal(u.data.qpos, again)  # deterministic
    # put_aside refuses the goal itself.
    with pytest.raises(InputError, match="is the current goal"):
        u.put_aside(u.goal, release)


def test_the_data_layer_drops_blockers_where_the_agent_releases_them() -> None:
    # data.first_frame keeps a copy of the agent's release point (data sits below the agent):
    # if the agent's default moves, move the copy too, or cleared demos no longer rebuild.
    from spacedex.agent import AgentConfig
    from spacedex.data.first_frame import ASIDE_RELEASE, aside_point
    from spacedex.scripted_paths import release_point

    assert tuple(AgentConfig().aside_release) == ASIDE_RELEASE
    for y in (0.14, -0.02, 0.0):
        held = np.array([0.47, y, 0.33])
        np.testing.assert_array_equal(
            aside_point(held), release_point(AgentConfig().aside_release, held)
        )


def test_cleared_demos_extend_a_dataset_and_rebuild_to_their_first_frame(tmp_path) -> None:
    from spacedex.data.goals import _rebuild_env, rebuild_first_frame
    from spacedex.sim.cameras import CameraRig
    from spacedex.sim.config import HEAD_CAMERAS

    out = tmp_path / "c"
    C.collect(_cfg(out, 1, seed_start=2, seed_stop=5), progress=False)
    summary = C.collect(
        _cfg(out, 3, seed_start=2, seed_stop=5, cleared_fraction=1.0), progress=False
    )
    assert summary["cleared_episodes"] == 1
    r = DatasetReader(out)
    # Seed 2 was collected plain (its blocker's removal); 3 is not blocked; 4 starts cleared.
    assert [(m["seed"], m["cleared"]) for m in r.episodes] == [(2, False), (3, False), (4, True)]
    env = _rebuild_env()
    try:
        rebuild_first_frame(env, r, 2)
        u = env.unwrapped
        assert u.goal == r.episodes[2]["object"] == u.world.scene.objects[0].name  # the target
        rig = CameraRig(u.model, r.image_size, u.world.seg_lookup)
        try:
            masks = np.stack([rig.segmentation(u.data, c) == u.goal_index for c in HEAD_CAMERAS])
        finally:
            rig.close()
        stored = r.read("head_mask", r.episode_range(2)[0], 2)
        assert np.array_equal(masks, stored.astype(bool))
    finally:
        env.close()


def test_removed_demos_start_at_home_after_the_experts_removal_and_store_their_goals(
    tmp_path, monkeypatch
) -> None:
    import spacedex.data.goals as G
    from spacedex.sim.robot import home_qpos

    out = tmp_path / "r"
    summary = C.collect(
        _cfg(out, 1, seed_start=2, seed_stop=3, max_steps=300, removed_fraction=1.0),
        progress=False,
    )
    assert summary["removed_episodes"] == 1
    r = DatasetReader(out)
    meta = r.episodes[0]
    assert meta["removed"] and not meta["cleared"] and meta["success"]
    assert meta["removal_steps"] > 0 and meta["target_moved_m"] >= 0.0
    env = C._env(32, 12)
    env.reset(seed=2, options={"split": "train"})
    assert meta["object"] == env.unwrapped.world.scene.objects[0].name  # the target, not a blocker
    first = r.episode_range(0)[0]
    np.testing.assert_allclose(r.read("proprio", first, 0)[:7], home_qpos()[:7], atol=1e-4)
    # The goals come from the episode, never from a rebuilt scene; a rebuild is refused.
    view = int(np.argmax(r.read("head_mask", first, 0).sum(axis=(1, 2))))
    monkeypatch.setattr(G, "_rebuild_env", lambda: pytest.fail("rebuilt a removed demo"))
    goals = G.episode_goals(r, np.array([0]), np.array([view]), shelf=True)
    np.testing.assert_array_equal(goals[0], np.float32(meta["goal_vectors"][f"{view}/shelf"]))
    with pytest.raises(InputError, match="starts after a real removal"):
        G.rebuild_first_frame(env, r, 0)


def test_removed_from_seed_leaves_the_seeds_below_it_plain(tmp_path) -> None:
    # Seed 2 is blocked; the removal is cut short at 15 steps, which is enough to see it tried.
    for from_seed, removed in [(3, False), (2, True)]:
        out = tmp_path / f"from{from_seed}"
        cfg = _cfg(out, 1, seed_start=2, seed_stop=3, removed_fraction=1.0,
                   removed_from_seed=from_seed)  # fmt: skip
        assert C.collect(cfg, progress=False)["removed_from_seed"] == from_seed
        (record,) = read_jsonl(out / C.LOG_NAME)
        assert bool(record.get("removed")) is removed, from_seed


def test_first_frame_goals_are_the_measured_goal_of_each_visible_view() -> None:
    from spacedex.data.goals import (
        first_frame_goals,
        measure_goal,
        perceived_goal,
        perceived_segmenter,
    )  # fmt: skip

    env = C._env(32, 12)
    obs = C.start_first_subtask(env, BLOCKED_SEEDS[0], "train", cleared=True)
    goals = first_frame_goals(env, obs["head_mask"])
    visible = [v for v in range(3) if obs["head_mask"][v].any()]
    keys = [f"{v}{suffix}" for v in visible for suffix in ("", "/shelf", "/perceived")]
    assert visible and sorted(goals) == sorted(keys)
    segmenter = perceived_segmenter()
    for v in visible:
        for shelf in (False, True):
            want = measure_goal(env, v, 32, obs["head_mask"][v], shelf=shelf)
            np.testing.assert_array_equal(goals[f"{v}/shelf" if shelf else f"{v}"], want)
        seen = perceived_goal(env, v, 32, obs["head_mask"][v], segmenter)
        np.testing.assert_array_equal(goals[f"{v}/perceived"], seen)


def test_action_noise_moves_the_arm_but_stores_the_experts_targets() -> None:
    env = C._env(32, 12)
    _, clean = C.run_episode(env, 0, "train", 0.0)
    _, noisy = C.run_episode(env, 0, "train", 0.0, action_noise=0.02)
    _, again = C.run_episode(env, 0, "train", 0.0, action_noise=0.02)
    for k in noisy:  # seeded: the same noise, the same episode
        assert np.array_equal(noisy[k], again[k]), k
    # The first target is the expert's own (same start state); the arm then moves elsewhere.
    np.testing.assert_array_equal(noisy["action"][0], clean["action"][0])
    arm = slice(0, 7)
    drift = np.abs(noisy["proprio"][1:, arm] - clean["proprio"][1:, arm]).max()
    assert drift > 1e-3
    # The noise itself: stationary std sigma on the arm, nothing on the hand.
    n = C.ArmNoise(0.02, seed=3, n_arm=7)
    samples = np.stack([n(np.zeros(22)) for _ in range(4000)])
    assert np.all(samples[:, 7:] == 0.0)
    assert 0.015 < samples[:, :7].std() < 0.025


def _wait_for(path: Path, lines: int, proc: subprocess.Popen, timeout: float) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and len(path.read_text().splitlines()) >= lines:
            return
        if proc.poll() is not None:
            raise AssertionError(f"collect exited early: {proc.returncode}")
        time.sleep(0.2)
    raise AssertionError("collect made no progress")


@pytest.mark.slow
def test_killed_collection_resumes_to_thesame_dataset(tmp_path) -> None:
    """A real SIGKILL mid-run (two worker processes), then the same command again. Six
    30-step episodes leave seconds between the first commit and the end, so the kill lands
    mid-run even on a loaded machine."""
    argv = [
        sys.executable, "-m", "spacedex.cli", "collect", "--out", str(tmp_path / "a"),
        "--episodes", "6", "--max-steps", "30", "--resolution", "32", "--keep-failures",
        "--recovery-fraction", "0.5", "--workers", "2", "--no-progress",
    ]  # fmt: skip
    with open(tmp_path / "first.err", "wb") as err:
        proc = subprocess.Popen(argv, start_new_session=True, stderr=err)
        try:
            _wait_for(tmp_path / "a" / C.LOG_NAME, 1, proc, 300)
        except AssertionError as e:
            raise AssertionError(f"{e}\n{(tmp_path / 'first.err').read_text()}") from None
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert DatasetReader(tmp_path / "a").n_episodes < 6
    done = subprocess.run(argv, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    C.collect(_cfg(tmp_path / "b", 6, max_steps=30), progress=False)
    same_dataset(tmp_path / "a", tmp_path / "b")


def test_cleared_fraction_one_warns_that_no_removal_is_demonstrated(tmp_path, capsys):
    cfg, _ = C.parse_args(["--out", str(tmp_path), "--episodes", "1", "--cleared-fraction", "1"])
    assert cfg.cleared_fraction == 1.0 and "no blocker removal" in capsys.readouterr().err
    C.parse_args(["--out", str(tmp_path), "--episodes", "1", "--cleared-fraction", "0.4"])
    assert capsys.readouterr().err == ""
