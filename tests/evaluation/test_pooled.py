"""spacedex compare A_s0,A_s1 B_s0,B_s1: methods pooled over their sampling seeds, with the
refusals that keep the pairing honest. The directories hold results.json files as spacedex
eval writes them, reduced to what compare reads."""

from __future__ import annotations

import json

import pytest

from spacedex.cli import main
from spacedex.errors import InputError
from spacedex.evaluation.metrics import rate
from spacedex.evaluation.pooled import write_pooled_comparison
from spacedex.io import atomic_write_json

CATEGORIES = ("cuboid", "cylinder", "spherical", "deformable")
IDS = [f"unseen/{100000 + i}/{CATEGORIES[i % 4]}/L{1 + i % 3}/oak_plain" for i in range(8)]


def _run(path, method, policy, seed, wins):
    """An evaluation directory whose trial i succeeded when i is in ``wins``."""
    outcomes = {t: i in wins for i, t in enumerate(IDS)}

    def by(key):
        return {k: rate(v for t, v in outcomes.items() if key(t) == k).to_dict() for k in {key(t) for t in IDS}}  # fmt: skip

    atomic_write_json(path / "results.json", {
        "method": method, "complete": True, "n_trials": 8, "n_planned": 8, "seed_set": "smoke-8",
        "trial_ids": IDS, "outcomes": outcomes, "overall": rate(outcomes.values()).to_dict(),
        "per_category": by(lambda t: t.split("/")[2]),
        "per_layer": by(lambda t: t.split("/")[3][1:]),
        "failures": {"no_grasp": 8 - len(wins)}, "provenance": [],
        "config": {"policy": str(policy), "agent": {"policy_seed": seed}},
    })  # fmt: skip
    return str(path)


@pytest.fixture
def runs(tmp_path):
    (tmp_path / "ckpt_a").mkdir()
    (tmp_path / "ckpt_b").mkdir()
    a, b = tmp_path / "ckpt_a", tmp_path / "ckpt_b"
    return {
        "a0": _run(tmp_path / "a0", "Full-s0", a, 0, {0, 1, 2, 3, 4}),
        "a1": _run(tmp_path / "a1", "Full-s1", a, 1, {0, 1, 2, 5}),
        "b0": _run(tmp_path / "b0", "Base-s0", b, 0, {0, 6}),
        "b1": _run(tmp_path / "b1", "Base-s1", b, 1, {1, 2, 7}),
    }


def test_two_methods_at_two_seeds_are_pooled_scene_by_scene(runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", f"{runs['a0']},{runs['a1']}", f"{runs['b0']},{runs['b1']}"]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    result = json.loads((out / "compare.json").read_text())
    assert result["methods"] == ["Full", "Base"] and result["seeds"] == [0, 1]  # suffix dropped
    assert result["pooled"]["Full"]["successes"] == 9 and result["pooled"]["Base"]["successes"] == 5
    pooled = result["pooled_tests_vs_reference"]["Base"]
    # Seed 0: Full alone on 1-4, Base alone on 6; seed 1: Full alone on 0 and 5, Base on 7.
    assert (pooled["n"], pooled["a_only"], pooled["b_only"]) == (16, 6, 2)
    assert pooled["difference"] == pytest.approx(-4 / 16)
    seeds = [s["tests_vs_reference"]["Base"] for s in result["per_seed"]]
    assert [(t["a_only"], t["b_only"]) for t in seeds] == [(4, 1), (2, 1)]
    assert "| Base | 2 | 3 | 31.2 | -25.0 |" in text
    # Every trial is won somewhere, none in all four runs (a method's seeds and the other's).
    assert result["coverage"] == {
        "runs": 4,
        "trials": 8,
        "every_run": 0,
        "some_run": 8,
        "no_run": 0,
    }
    assert "Across all 4 runs: 0 of 8 trials succeed in every run, 8 in at least one" in text
    assert "| Rigid Cuboids | 4 |" in text  # pooled per category: 2 scenes x 2 seeds
    # Layer 1 holds trials 0, 3, 6: Full wins 0, 3 at seed 0 and 0 at seed 1, 3 of 6.
    assert "| 1 (bottom) | 6 | 50.0 [18.8, 81.2] |" in text
    for plot in ("success_by_category", "success_by_layer", "failure_breakdown"):
        assert (out / f"{plot}.png").stat().st_size > 1000


def test_pooling_refuses_what_would_pair_the_wrong_trials(runs, tmp_path, capsys):
    cases = [
        ([f"{runs['a0']},{runs['a1']}", f"{runs['b1']},{runs['b0']}"], "same seed order"),
        ([f"{runs['a0']},{runs['a0']}", f"{runs['b0']},{runs['b1']}"], "repeat a policy_seed"),
        ([f"{runs['a0']},{runs['b1']}", f"{runs['b0']},{runs['a1']}"], "different policies"),
        ([f"{runs['a0']},{runs['a1']}", runs["b0"]], "one directory per sampling seed"),
    ]
    for dirs, named in cases:
        assert main(["compare", *dirs]) == 2
        assert named in capsys.readouterr().err
    # A run on other trials is named with its seed.
    res = json.loads((tmp_path / "b1" / "results.json").read_text())
    res["trial_ids"] = res["trial_ids"][:4]
    atomic_write_json(tmp_path / "b1" / "results.json", res)
    with pytest.raises(InputError, match=r"Base \(seed 1\)"):
        write_pooled_comparison([[runs["a0"], runs["a1"]], [runs["b0"], runs["b1"]]], None)


def test_separate_training_runs_are_pooled_with_training_runs(runs, tmp_path, capsys):
    # Two checkpoints of each method (trained at two training seeds), both at sampling seed 0.
    for name in ("ckpt_a1", "ckpt_b1"):
        (tmp_path / name).mkdir()
    a1 = _run(tmp_path / "a1t", "Full-t1", tmp_path / "ckpt_a1", 0, {0, 1, 2, 5})
    b1 = _run(tmp_path / "b1t", "Base-t1", tmp_path / "ckpt_b1", 0, {1, 2, 7})
    argv = ["compare", f"{runs['a0']},{a1}", f"{runs['b0']},{b1}"]
    assert main(argv) == 2 and "--training-runs" in capsys.readouterr().err
    out = tmp_path / "cmp"
    assert main([*argv, "--training-runs", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    result = json.loads((out / "compare.json").read_text())
    assert result["pooled_over"] == "training runs" and result["seeds"] == [0, 0]
    assert result["methods"] == ["Full-s0", "Base-s0"]  # each named by its first run
    pooled = result["pooled_tests_vs_reference"]["Base-s0"]
    assert (pooled["n"], pooled["a_only"], pooled["b_only"]) == (16, 6, 2)
    assert "over 2 training runs" in text and "| Base-s0 | run 2 (seed 0) |" in text
    # The same checkpoint at the same seed twice is not two training runs.
    same = ["compare", "--training-runs", f"{runs['a0']},{runs['a0']}", f"{runs['b0']},{b1}"]
    assert main(same) == 2 and "twice" in capsys.readouterr().err
    assert main(["compare", "--training-runs", runs["a0"], runs["b0"]]) == 2
    assert "several directories" in capsys.readouterr().err


def test_eval_at_several_seeds_then_compare_pools_them(tmp_path, monkeypatch, capsys):
    """The real evaluation (a tiny random policy, 1 trial of 8 steps) at sampling seeds 0-1,
    resumed, then compared as one method per directory."""
    from eval_helpers import TINY_POLICY

    from spacedex.evaluation import runner

    ran: list[int] = []
    original = runner.TrialWorker.run
    monkeypatch.setattr(
        runner.TrialWorker,
        "run",
        lambda self, spec, v: ran.append(spec.index) or original(self, spec, v),
    )
    args = ["eval", "--policy", "random:cpu", "--planner", "cpu", "--seed-set", "smoke-8",
            "--trials", "1", "--image-size", "32", "--max-steps", "8", "--no-progress",
            "--torch-threads", "1", "--policy-seeds", "0:2"]  # fmt: skip
    for k, v in TINY_POLICY.items():
        args += ["--policy-set", f"{k}={v}"]
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([*args, "--out", str(a), "--method", "tiny"]) == 0
    sweep = json.loads((a / "seeds.json").read_text())
    assert sweep["policy_seeds"] == [0, 1] and sweep["trials_per_seed"] == 1
    assert sweep["pooled"]["trials"] == 2 and ran == [0, 0]
    for k in (0, 1):
        run = json.loads((a / f"seed_{k}" / "results.json").read_text())
        assert run["method"] == f"tiny-s{k}" and run["config"]["agent"]["policy_seed"] == k
    assert main([*args, "--out", str(a), "--method", "tiny"]) == 0  # resumed: nothing runs
    assert ran == [0, 0]
    assert main([*args, "--out", str(b), "--method", "other", "--policy-set", "init_seed=1"]) == 0
    capsys.readouterr()
    assert main(["compare", str(a), str(b), "--out", str(tmp_path / "cmp")]) == 0
    result = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert result["methods"] == ["tiny", "other"] and result["seeds"] == [0, 1]
    assert result["pooled_tests_vs_reference"]["other"]["n"] == 2
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "c"), "--agent-set", "policy_seed=1"]) == 2
    assert "not --agent-set policy_seed" in capsys.readouterr().err
