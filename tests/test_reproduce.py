"""spacedex reproduce: the real chain at toy size (the scripted expert's demos, real training,
real trials, the report), stage selection and resume, stale evaluations, bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

import spacedex.evaluation.runner as runner
import spacedex.train as train_mod
from spacedex.errors import InputError
from spacedex.reproduce import STAGES_FILE, StageLog, main, parse_stages, stage_rates
from spacedex.rundiff import diff_runs

sys.path.insert(0, str(Path(__file__).resolve().parent / "data"))
from data_helpers import write_synthetic_dataset  # noqa: E402

# Tiny models of the real classes (policy.wrist_layers is left at the cpu preset's 1: the
# baseline's own wrist_layers=0 may not be overridden).
TINY_TRAIN = [
    "policy.image_size=28", "policy.vision_width=32", "policy.vision_layers=1",
    "policy.vision_heads=2", "policy.mask_channels=8", "policy.d_model=32",
    "policy.xattn_heads=2", "policy.dit_layers=1", "policy.dit_heads=2", "policy.horizon=8",
    "policy.n_action_steps=4", "policy.num_inference_steps=2", "warmup_steps=1",
    "batch_size=4", "log_every=1", "checkpoint_every=2", "num_threads=2",
]  # fmt: skip


def _argv(out: Path, *extra: str, steps: int = 4) -> list[str]:
    return [
        "--preset", "cpu", "--out", str(out), "--episodes", "3", "--collect-max-steps", "8",
        "--keep-failures", "--image-size", "32", "--train-steps", str(steps),
        "--seed-set", "smoke-8", "--trials", "2", "--planner", "cpu", "--eval-max-steps", "6",
        "--torch-threads", "1", "--no-progress", *extra, "--train-set", *TINY_TRAIN,
    ]  # fmt: skip


@pytest.fixture
def counters(monkeypatch):
    """Count real training runs and real trials (both still run)."""
    calls = {"train": [], "trials": []}
    real_train, real_run = train_mod.train, runner.TrialWorker.run

    def counting_train(cfg, data, out, progress=True):
        calls["train"].append(Path(out).name)
        return real_train(cfg, data, out, progress=progress)

    def counting_run(self, spec, video_path):
        calls["trials"].append(spec.index)
        return real_run(self, spec, video_path)

    monkeypatch.setattr(train_mod, "train", counting_train)
    monkeypatch.setattr(runner.TrialWorker, "run", counting_run)
    return calls


def test_stages_parse_in_chain_order():
    assert parse_stages(None) == ["collect", "train", "eval", "report"]
    assert parse_stages("report,collect") == ["collect", "report"]
    with pytest.raises(InputError, match=r"unknown stage\(s\) \['fit'\]"):
        parse_stages("collect,fit")


def test_stage_rates():
    stages = {
        "collect": {"status": "done", "wall_s": 30.0, "units": {"episodes": 5, "attempts": 9}},
        "train": {"status": "done", "wall_s": 10.0, "units": {"samples": 400, "models": 2}},
        "eval": {"status": "failed", "wall_s": 0.0, "units": {}},
    }
    r = stage_rates(stages)
    assert r["collect"]["episodes_per_min"] == 10.0 and r["collect"]["attempts"] == 9
    assert r["train"]["samples_per_s"] == 40.0
    assert r["eval"]["trials_per_min"] is None and r["eval"]["status"] == "failed"


def test_an_interrupted_stage_counts_its_work_with_its_time(tmp_path):
    total = {"n": 5}  # there before the stage first started: not its work

    def count() -> dict[str, int]:
        return {"episodes": total["n"]}

    def killed() -> bool:
        total["n"] += 3
        raise KeyboardInterrupt

    def rest() -> bool:
        total["n"] += 2
        return True

    with pytest.raises(KeyboardInterrupt):
        StageLog(tmp_path).run("collect", killed, count)
    st = StageLog(tmp_path).get("collect")
    assert st["status"] == "interrupted" and st["units"] == {"episodes": 3}
    st = StageLog(tmp_path).run("collect", rest, count)
    assert st["status"] == "done" and st["units"] == {"episodes": 5} and st["wall_s"] > 0
    st = StageLog(tmp_path).run("collect", lambda: None, count)  # nothing left to do
    assert st["skipped"] and st["units"] == {"episodes": 5}


def test_chain_end_to_end_reruns_the_same_then_resumes(tmp_path, counters, capsys):
    out = tmp_path / "rep"
    # Collection alone first: only its stage runs and is recorded.
    assert main(_argv(out, "--stages", "collect")) == 0
    stages = json.loads((out / STAGES_FILE).read_text())
    assert list(stages) == ["collect"] and stages["collect"]["units"]["episodes"] == 3
    assert (out / "data" / "dataset.zarr").is_dir() and counters["train"] == []

    assert main(_argv(out)) == 0
    assert counters["train"] == ["full", "dexgraspvla"] and counters["trials"] == [0, 1, 0, 1]
    stages = json.loads((out / STAGES_FILE).read_text())
    assert stages["collect"]["skipped"] and stages["collect"]["units"]["episodes"] == 3
    assert stages["train"]["units"] == {"samples": 2 * 4 * 4, "models": 2}
    assert stages["eval"]["units"] == {"trials": 4} and stages["eval"]["wall_s"] > 0
    text = (out / "report.md").read_text()
    assert "| Object Category | Trials | DexGraspVLA SR % | SpaceDex SR % |" in text
    assert "Preset `cpu`, recipe `paper`" in text
    assert "Agent settings other than AgentConfig's defaults: `planner=cpu`." in text
    assert (
        "| **Overall Average** | 2 |" in text and "McNemar" in text and "`cpu_dexgraspvla`" in text
    )
    report = json.loads((out / "report.json").read_text())
    assert report["methods"] == ["SpaceDex", "DexGraspVLA"] and report["n_trials"] == 2
    plan = json.loads((out / "reproduce.json").read_text())
    assert plan["methods"]["full"]["train"]["policy"]["include_failures"] is True

    # The same chain from nothing in one go is the same run: demos, weights and trial records.
    assert main(_argv(tmp_path / "again")) == 0
    same = diff_runs(out, tmp_path / "again")
    assert same["same"], same
    assert {s: sorted(p) for s, p in same["stages"].items()} == {
        "data": ["dataset"], "train": ["dexgraspvla", "full"], "eval": ["DexGraspVLA", "SpaceDex"]
    }  # fmt: skip

    # Everything complete: the rerun trains nothing, runs no trial, keeps the measured times.
    counters["train"].clear()
    counters["trials"].clear()
    assert main(_argv(out)) == 0
    assert counters == {"train": [], "trials": []}
    again = json.loads((out / STAGES_FILE).read_text())
    assert all(again[s]["skipped"] for s in ("collect", "train", "eval", "report"))
    assert again["train"]["wall_s"] == stages["train"]["wall_s"]

    # Longer training resumes both runs; their old evaluations are then refused, not mixed in.
    assert main(_argv(out, "--stages", "train", steps=6)) == 0
    assert counters["train"] == ["full", "dexgraspvla"]
    capsys.readouterr()
    assert main(_argv(out, "--stages", "eval", steps=6)) == 2
    assert "holds trials of an older checkpoint of SpaceDex" in capsys.readouterr().err
    assert json.loads((out / STAGES_FILE).read_text())["eval"]["status"] == "failed"


def test_bad_input_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(_argv(out, "--seed-set", "nope")[: -len(TINY_TRAIN) - 1]) == 2
    assert "unknown seed set 'nope'" in capsys.readouterr().err
    assert main(["--out", str(out), "--episodes", "0"]) == 2
    assert "--episodes 0: expected a positive integer" in capsys.readouterr().err
    assert main(["--out", str(out), "--entry-rise", "0.5"]) == 2
    assert "--entry-rise 0.5: expected 0 .. 0.1 m" in capsys.readouterr().err
    assert main(["--out", str(out), "--removed-fraction", "2"]) == 2
    assert "--removed-fraction 2.0: expected a number in [0, 1]" in capsys.readouterr().err
    assert main(["--out", str(out), "--removed-from-seed", "-1"]) == 2
    assert "--removed-from-seed -1: expected a seed >= 0" in capsys.readouterr().err
    assert main(["--out", str(out), "--expert-set", "alongg=0.01"]) == 2
    assert "unknown key 'alongg'" in capsys.readouterr().err
    assert main(["--out", str(out), "--collect-sim-set", "shelf_paint=purple"]) == 2
    assert "shelf_paint='purple'" in capsys.readouterr().err
    assert main(["--out", str(out), "--train-workers", "0"]) == 2
    assert "--train-workers 0: expected an integer from 1 to" in capsys.readouterr().err
    assert main(["--out", str(out), "--data", str(tmp_path / "none")]) == 2
    assert "holds no dataset" in capsys.readouterr().err
    assert not out.exists()


def test_given_dataset_skips_collection(tmp_path, monkeypatch):
    """--data: no collection; training refuses a dataset the filters leave empty."""
    import spacedex.expert.collect as collect_mod

    monkeypatch.setattr(collect_mod, "main", lambda argv: pytest.fail("collect ran"))
    data = write_synthetic_dataset(tmp_path / "ds", n_episodes=2, length=10, failures=(0, 1))
    out = tmp_path / "o"
    with pytest.raises(InputError, match="no episode of .* is left for variant 'full'"):
        from spacedex.reproduce import build_parser, reproduce

        args = build_parser().parse_args(
            [
                "--out",
                str(out),
                "--data",
                str(data),
                "--stages",
                "collect,train",
                "--seed-set",
                "smoke-8",
                "--train-set",
                *TINY_TRAIN,
            ]  # fmt: skip
        )
        reproduce(args)
    assert json.loads((out / STAGES_FILE).read_text())["train"]["status"] == "failed"


def test_demo_settings_reach_the_collect_stage(tmp_path, monkeypatch):
    import spacedex.expert.collect as collect_mod

    seen: list[list[str]] = []
    monkeypatch.setattr(collect_mod, "main", lambda argv: seen.append(argv) or 1)
    out = tmp_path / "o"
    argv = _argv(out, "--stages", "collect", "--entry-rise", "0.03", "--expert-set",
                 "blocker_along=0.01", "--collect-sim-set", "shelf_paint=random")  # fmt: skip
    assert main(argv) == 2  # the stubbed collect fails, after it was called once
    (called,) = seen
    tail = " ".join(called)
    assert "--entry-rise 0.03" in tail and "--expert-set blocker_along=0.01" in tail
    assert "--sim-set shelf_paint=random" in tail
    plan = json.loads((out / "reproduce.json").read_text())["collect"]
    assert plan["expert_set"] == ["blocker_along=0.01"] and plan["sim_set"] == [
        "shelf_paint=random"
    ]


def test_a_recipe_sets_the_chain_and_a_given_flag_wins(tmp_path, monkeypatch):
    import spacedex.expert.collect as collect_mod

    seen: list[list[str]] = []
    monkeypatch.setattr(collect_mod, "main", lambda argv: seen.append(argv) or 1)
    out = tmp_path / "o"
    argv = ["--recipe", "painted", "--out", str(out), "--stages", "collect", "--seed-set",
            "smoke-8", "--agent-set", "hold_lift_m=0.05", "--no-progress"]  # fmt: skip
    assert main(argv) == 2  # the stubbed collect fails, after it was called once
    tail = " ".join(seen[0])
    assert "--episodes 240" in tail and "--entry-rise 0.03" in tail and "--no-progress" in tail
    assert "--expert-set blocker_along=0.01" in tail and "--sim-set shelf_paint=random" in tail
    plan = json.loads((out / "reproduce.json").read_text())
    assert plan["recipe"] == "painted"
    assert plan["eval"]["agent"]["shelf_guard"] is True
    assert plan["eval"]["agent"]["hold_lift_m"] == 0.05  # the flag over the recipe's 0.045
    for method in plan["methods"].values():
        assert method["train"]["max_steps"] == 7000 and method["train"]["warmup_steps"] == 700

    seen.clear()
    argv = ["--recipe", "shipped", "--out", str(tmp_path / "r"), "--stages", "collect",
            "--seed-set", "smoke-8", "--no-progress"]  # fmt: skip
    assert main(argv) == 2
    tail = " ".join(seen[0])
    assert "--episodes 320" in tail and "--removed-fraction 1.0 --removed-from-seed 270" in tail
    assert "--sim-set shelf_paint=random" in tail
    assert json.loads((tmp_path / "r" / "reproduce.json").read_text())["collect"]["removed_from_seed"] == 270  # fmt: skip

    seen.clear()
    argv = ["--out", str(tmp_path / "p"), "--stages", "collect", "--seed-set", "smoke-8"]
    assert main([*argv, "--no-progress"]) == 2
    plan = json.loads((tmp_path / "p" / "reproduce.json").read_text())
    assert plan["recipe"] == "paper" and plan["collect"]["episodes"] == 300
    assert plan["eval"]["agent"]["shelf_guard"] is False and plan["collect"]["entry_rise"] == 0.0
