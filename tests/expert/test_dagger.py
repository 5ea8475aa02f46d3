"""spacedex dagger: takeovers start at the policy's own restored states, the base dataset is
kept, a re-run resumes, and bad arguments or changed settings are refused."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "evaluation"))
from data_helpers import write_synthetic_dataset  # noqa: E402
from eval_helpers import TINY_POLICY  # noqa: E402

from spacedex.data import DatasetReader, SequenceDataset  # noqa: E402
from spacedex.errors import InputError, SpaceDexError  # noqa: E402
from spacedex.expert import dagger as D  # noqa: E402
from spacedex.io import read_jsonl  # noqa: E402


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A tiny randomly initialised SpaceDexPolicy saved as a checkpoint (the real class)."""
    from spacedex.evaluation.policies import load_eval_policy
    from spacedex.expert.collect import _env

    policy = load_eval_policy("random:cpu", {**TINY_POLICY, "n_action_steps": 4}, _env(32, 14))
    return policy.save_pretrained(tmp_path_factory.mktemp("ckpt") / "tiny")


def _cfg(checkpoint: Path, out: Path, **kw) -> D.DaggerConfig:
    base = dict(policy=str(checkpoint), out=out, seed_start=3, seed_stop=4, backs=(2, 5),
                resolution=32, policy_steps=8, expert_steps=6, keep_failures=True)  # fmt: skip
    return D.DaggerConfig(**{**base, **kw})


def test_takeovers_start_at_the_policys_states_and_resume(tmp_path, checkpoint) -> None:
    base = write_synthetic_dataset(tmp_path / "base", n_episodes=2, length=10, image_size=32)
    (base / D.GOALS_NAME).write_text('{"goal_fields": 11, "goals": {"0/1/0": [0.5]}}')
    cfg = _cfg(checkpoint, tmp_path / "d", base=base)
    summary = D.run(cfg, progress=False)
    # The demos' measured goal vectors come along: they keep their episode indices.
    assert (tmp_path / "d" / D.GOALS_NAME).read_text() == (base / D.GOALS_NAME).read_text()
    (record,) = read_jsonl(tmp_path / "d" / D.LOG_NAME)
    assert not record["policy_success"] and summary["takeovers"] == 2
    t = record["policy_steps"]
    reader = DatasetReader(tmp_path / "d")
    assert reader.n_episodes == 2 + summary["stored_this_run"] == 4
    assert [m["seed"] for m in reader.episodes[:2]] == [0, 1]  # the base's demos come first
    taken = reader.episodes[2:]
    assert [m["takeover"]["step"] for m in taken] == [t - 5, t - 2]
    assert all(m["view"] == record["view"] and m["perturbation"] is None for m in taken)
    # Each episode's first frame is the policy's state at its takeover step: replay the
    # (deterministic) rollout and restore that snapshot.
    from spacedex.expert.collect import _env
    from spacedex.policy import load_policy

    env = _env(32, 14)
    again, snaps = D.rollout(env, load_policy(checkpoint), 3, "train", 8)
    assert again["policy_steps"] == t
    for k, m in enumerate(taken):
        obs = env.unwrapped.restore(snaps[m["takeover"]["step"]])
        first = reader.episode(2 + k)["proprio"][0]
        np.testing.assert_array_equal(first, obs["proprio"])
    ds = SequenceDataset(tmp_path / "d", horizon=4, include_failures=True)
    assert list(ds.views[2:]) == [record["view"]] * 2
    # A re-run resumes: nothing is attempted again; other settings are refused.
    assert D.run(cfg, progress=False)["stored_this_run"] == 0
    assert DatasetReader(tmp_path / "d").n_episodes == 4
    with pytest.raises(InputError, match="backs"):
        D.run(_cfg(checkpoint, tmp_path / "d", backs=(3,)), progress=False)


@pytest.mark.parametrize(
    "args, match",
    [
        (["--seeds", "5:"], "closed range"),
        (["--seeds", "0:2", "--back", "0"], "--back"),
        (["--seeds", "0:2", "--back", "x"], "--back"),
        (["--seeds", "0:2", "--split", "test"], "--split"),
        (["--seeds", "0:2", "--expert-steps", "0"], "--expert-steps"),
    ],
)
def test_bad_arguments_are_refused(args, match) -> None:
    with pytest.raises(InputError, match=match):
        D.parse_args(["--policy", "p", "--out", "o", *args])


def test_the_simulator_takes_the_base_datasets_overrides(tmp_path, checkpoint) -> None:
    """A painted-shelf demo set's takeovers are painted too; --sim-set adds to the base's."""
    import json

    from spacedex.expert.collect import _ENV_CACHE

    base = write_synthetic_dataset(tmp_path / "base", n_episodes=1, length=10, image_size=32)
    (base / "collect_config.json").write_text(
        json.dumps({"sim_overrides": {"shelf_paint": "random"}})
    )
    args = ["--policy", str(checkpoint), "--out", str(tmp_path / "d"), "--seeds", "3:4"]
    cfg, _ = D.parse_args([*args, "--base", str(base)])
    assert cfg.sim_overrides == {"shelf_paint": "random"}
    cfg, _ = D.parse_args([*args, "--base", str(base), "--sim-set", "shelf_paint=variant"])
    assert cfg.sim_overrides == {"shelf_paint": "variant"}
    assert D.parse_args(args)[0].sim_overrides == {}
    for bad, match in (("shelf_paint=purple", "shelf_paint='purple'"), ("max_steps=9", "dagger")):
        with pytest.raises(SpaceDexError, match=match):
            D.parse_args([*args, "--sim-set", bad])
    D.run(_cfg(checkpoint, tmp_path / "d", sim_overrides={"shelf_paint": "random"}), progress=False)
    painted = [e for e in _ENV_CACHE.values() if e.unwrapped.cfg.shelf_paint == "random"]
    assert painted and painted[0].unwrapped.cfg.image_size == 32
    with pytest.raises(InputError, match="sim_overrides"):  # pinned: a resume must match
        D.run(_cfg(checkpoint, tmp_path / "d"), progress=False)


def test_the_takeover_expert_is_the_base_demos_expert(tmp_path, checkpoint, monkeypatch) -> None:
    """Takeovers are labelled by the expert the demos were collected with (its entry rise and
    overrides from collect_config.json), pinned for a resume; a bad base setting is named."""
    import json

    from spacedex.expert import side_grasp

    base = write_synthetic_dataset(tmp_path / "base", n_episodes=1, length=10, image_size=32)
    (base / "collect_config.json").write_text(
        json.dumps({"entry_rise": 0.03, "expert_overrides": {"blocker_along": 0.01}})
    )
    args = ["--policy", str(checkpoint), "--out", str(tmp_path / "d"), "--seeds", "3:4"]
    cfg, _ = D.parse_args([*args, "--base", str(base)])
    assert (cfg.entry_rise, cfg.expert_overrides) == (0.03, {"blocker_along": 0.01})
    seen = []
    real_init = side_grasp.SideGrasp.__init__

    def spy(self, config=None):
        seen.append(config)
        real_init(self, config)

    monkeypatch.setattr(side_grasp.SideGrasp, "__init__", spy)
    D.run(_cfg(checkpoint, tmp_path / "d", base=base, entry_rise=0.03,
               expert_overrides={"blocker_along": 0.01}), progress=False)  # fmt: skip
    assert seen and all(c.entry_rise == 0.03 and c.blocker_along == 0.01 for c in seen)
    with pytest.raises(InputError, match="entry_rise"):  # pinned: a resume must match
        D.run(_cfg(checkpoint, tmp_path / "d", base=base), progress=False)
    (base / "collect_config.json").write_text(json.dumps({"expert_overrides": {"nope": 1}}))
    with pytest.raises(SpaceDexError, match="nope"):
        D.parse_args([*args, "--base", str(base)])


def test_a_missing_checkpoint_or_base_is_named(tmp_path, checkpoint) -> None:
    with pytest.raises(InputError, match="nope"):
        D.run(_cfg(tmp_path / "nope", tmp_path / "a"), progress=False)
    with pytest.raises(InputError, match="--base"):
        D.run(_cfg(checkpoint, tmp_path / "b", base=tmp_path / "empty"), progress=False)


def test_the_state_reference_policy_runs_under_dagger(tmp_path) -> None:
    """A privileged StatePolicy is reset with the env and takes no chunk seed."""
    from spacedex.policy.state import StatePolicy, StatePolicyConfig

    ckpt = StatePolicy(StatePolicyConfig(hidden=8, layers=1, n_action_steps=4)).save_pretrained(
        tmp_path / "state"
    )
    D.run(_cfg(ckpt, tmp_path / "d"), progress=False)
    (record,) = read_jsonl(tmp_path / "d" / D.LOG_NAME)
    assert "error" not in record and record["policy_steps"] > 0
