"""spacedex ablate: the plan of runs, resume skipping (fast, training stubbed), and one end-to-end
run on a tiny synthetic dataset (real training, real simulator, 2 variants, 2 trials)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from eval_helpers import tiny_eval_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "policy"))
from data_helpers import write_synthetic_dataset  # noqa: E402
from policy_helpers import PLAIN_SETS  # noqa: E402

import spacedex.evaluation.runner as runner  # noqa: E402
import spacedex.train as train_mod  # noqa: E402
from spacedex.errors import InputError  # noqa: E402
from spacedex.evaluation.ablate import (  # noqa: E402
    DONE_FILE,
    ablate_main,
    check_reused,
    parse_reuse,
    parse_variants,
    plan_runs,
    preset_for,
    run_ablate,
    train_variants,
)

TINY_TRAIN = [
    "policy.image_size=28", "policy.vision_width=32", "policy.vision_layers=1",
    "policy.vision_heads=2", "policy.mask_channels=8", "policy.d_model=32",
    "policy.xattn_heads=2", "policy.dit_layers=1", "policy.dit_heads=2", "policy.wrist_layers=1",
    "policy.horizon=8", "policy.n_action_steps=4", "policy.num_inference_steps=2",
    "warmup_steps=1", "batch_size=4", "log_every=1", "checkpoint_every=2", "num_threads=2",
    *PLAIN_SETS,
]  # fmt: skip


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ablate")
    return write_synthetic_dataset(root / "ds", n_episodes=3, length=10, recovery=(1,))


def test_presets_and_plan_of_runs(tmp_path):
    assert [preset_for("cpu", k) for k in ("full", "no_separation", "dexgraspvla")] == [
        "cpu", "cpu_no_separation", "cpu_dexgraspvla"]  # fmt: skip
    assert [preset_for("paper", k) for k in ("full", "single_camera")] == ["paper", "single_camera"]
    runs = plan_runs(tmp_path, "cpu", parse_variants(None), {"lr": 3e-4}, max_steps=5)
    assert [r.key for r in runs] == [
        "full", "no_separation", "no_recovery", "single_camera", "dexgraspvla"]  # fmt: skip
    assert [r.name for r in runs][:2] == ["SpaceDex", "w/o Arm-Hand Separation"]
    # One config for all: the same training fields, only the ablation's policy fields differ.
    assert {r.train_cfg.lr for r in runs} == {3e-4} and {r.train_cfg.max_steps for r in runs} == {5}
    by = {r.key: r.train_cfg.policy for r in runs}
    assert by["full"].arm_hand_separation and not by["no_separation"].arm_hand_separation
    assert by["full"].include_recovery and not by["no_recovery"].include_recovery
    assert by["single_camera"].head_view == "front" and not by["dexgraspvla"].use_tactile
    assert by["full"].d_model == by["dexgraspvla"].d_model
    assert runs[1].train_dir == tmp_path / "train" / "no_separation"
    assert runs[1].eval_dir == tmp_path / "eval" / "w_o_Arm-Hand_Separation"
    # The full model always comes first.
    assert parse_variants("no_recovery,full") == ["full", "no_recovery"]


def test_plan_refuses_bad_variants_and_clashing_overrides(tmp_path):
    with pytest.raises(InputError, match="must include 'full'"):
        parse_variants("no_separation,dexgraspvla")
    with pytest.raises(InputError, match=r"unknown variant\(s\) \['nope'\]"):
        parse_variants("full,nope")
    with pytest.raises(InputError, match="at least one other"):
        parse_variants("full")
    with pytest.raises(InputError, match="would overwrite what the 'no_separation' variant"):
        plan_runs(tmp_path, "cpu", ["full", "no_separation"], {"policy.arm_hand_separation": True})
    with pytest.raises(InputError, match="--preset-family 'gpu'"):
        preset_for("gpu", "full")


@pytest.fixture
def fake_train(monkeypatch):
    """Stub training: record the call, write what a finished run leaves behind."""
    calls: list[tuple[str, int]] = []

    def train(cfg, data_dir, out_dir, progress=True):
        out = Path(out_dir)
        calls.append((out.name, cfg.max_steps))
        (out / "latest").mkdir(parents=True, exist_ok=True)
        (out / "latest" / "model.safetensors").write_bytes(b"x")
        (out / "state").mkdir(exist_ok=True)
        (out / "state" / "latest.json").write_text(json.dumps({"step": cfg.max_steps}))
        return {"step": cfg.max_steps, "total_steps": cfg.max_steps, "loss": 1.0}

    monkeypatch.setattr(train_mod, "train", train)
    return calls


def test_resume_skips_finished_training_and_resumes_changed_runs(tmp_path, data_dir, fake_train):
    runs = plan_runs(tmp_path, "cpu", ["full", "no_separation"], max_steps=3)
    assert [r.status(data_dir) for r in runs] == ["train", "train"]
    train_variants(runs, data_dir, progress=False)
    assert fake_train == [("full", 3), ("no_separation", 3)]
    assert [r.status(data_dir) for r in runs] == ["trained", "trained"]
    assert (runs[0].train_dir / DONE_FILE).is_file()

    fake_train.clear()
    out = train_variants(runs, data_dir, progress=False)
    assert fake_train == [] and all(v["skipped"] for v in out.values())

    # A longer schedule is not finished: the run resumes (the train loop continues its state).
    longer = plan_runs(tmp_path, "cpu", ["full", "no_separation"], max_steps=6)
    assert [r.status(data_dir) for r in longer] == ["resume", "resume"]
    # A killed run (no marker) is resumed too, the finished one is skipped.
    (runs[1].train_dir / DONE_FILE).unlink()
    fake_train.clear()
    train_variants(runs, data_dir, progress=False)
    assert fake_train == [("no_separation", 3)]


def test_reuse_takes_a_run_trained_elsewhere(tmp_path, data_dir, fake_train, capsys):
    mine = tmp_path / "mine"
    reuse = parse_reuse([f"full={mine}"], ["full", "no_recovery"])
    runs = plan_runs(tmp_path / "o", "cpu", ["full", "no_recovery"], max_steps=3, reuse=reuse)
    assert runs[0].train_dir == mine and runs[0].reused and not runs[1].reused
    with pytest.raises(InputError, match="no training run there"):
        check_reused(runs, data_dir)
    # What `spacedex train` leaves: the run, and a config.json in the marker's layout.
    train_mod.train(runs[0].train_cfg, data_dir, mine)
    (mine / "config.json").write_text(json.dumps(runs[0].done_marker(data_dir)))
    check_reused(runs, data_dir)
    assert [r.status(data_dir) for r in runs] == ["trained", "train"]
    fake_train.clear()
    out = train_variants(runs, data_dir, progress=False)
    assert fake_train == [("no_recovery", 3)]
    assert out["full"] == {"step": 3, "skipped": True} and not (mine / DONE_FILE).exists()
    assert not (tmp_path / "o" / "train" / "full").exists()

    # A longer schedule resumes the reused run in place; another config is refused up front.
    longer = plan_runs(tmp_path / "o", "cpu", ["full", "no_recovery"], max_steps=6, reuse=reuse)
    check_reused(longer, data_dir)
    assert longer[0].status(data_dir) == "resume"
    other = plan_runs(tmp_path / "o", "cpu", ["full", "no_recovery"], {"lr": 3e-4}, 3, reuse)
    with pytest.raises(InputError, match=r"differs from the 'full' variant's config in \['train.lr'\]"):  # fmt: skip
        check_reused(other, data_dir)
    argv = ["--data", str(data_dir), "--out", str(tmp_path / "o"), "--variants",
            "full,no_recovery", "--max-steps", "3", "--seed-set", "smoke-8", "--plan",
            "--reuse", f"full={mine}"]  # fmt: skip
    assert ablate_main(argv) == 0
    plan = json.loads(capsys.readouterr().out)
    assert [(r["key"], r["status"], r["train_dir"]) for r in plan["runs"]] == [
        ("full", "trained", str(mine)), ("no_recovery", "trained", str(tmp_path / "o" / "train" / "no_recovery"))]  # fmt: skip

    for bad, match in (("full", "expected KEY=DIR"), ("full=", "expected KEY=DIR"),
                       ("dexgraspvla=x", "not among the variants")):  # fmt: skip
        with pytest.raises(InputError, match=match):
            parse_reuse([bad], ["full", "no_recovery"])
    with pytest.raises(InputError, match="names 'full' twice"):
        parse_reuse(["full=a", "full=b"], ["full", "no_recovery"])


def test_plan_flag_prints_runs_and_runs_nothing(tmp_path, data_dir, fake_train, capsys):
    argv = ["--data", str(data_dir), "--out", str(tmp_path / "o"), "--variants",
            "full,dexgraspvla", "--max-steps", "4", "--seed-set", "smoke-8", "--plan",
            "--reuse-eval", "dexgraspvla=runs/eval_b"]  # fmt: skip
    assert ablate_main(argv) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["seed_set"] == "smoke-8" and plan["n_trials"] == 8
    assert [(r["key"], r["preset"], r["status"]) for r in plan["runs"]] == [
        ("full", "cpu", "train"), ("dexgraspvla", "cpu_dexgraspvla", "train")]  # fmt: skip
    assert [r["eval_from"] for r in plan["runs"]] == [None, "runs/eval_b"]
    assert fake_train == [] and not (tmp_path / "o").exists()


def test_bad_seed_set_or_data_is_refused_before_any_training(tmp_path, data_dir, fake_train):
    base = tiny_eval_config(seed_set="nope")
    with pytest.raises(InputError, match="unknown seed set 'nope'"):
        run_ablate(data_dir, tmp_path / "o", base, keys=["full", "no_separation"], max_steps=2)
    with pytest.raises(InputError, match="holds no dataset"):
        run_ablate(tmp_path / "none", tmp_path / "o", tiny_eval_config(), keys=["full", "no_separation"])  # fmt: skip
    plain = write_synthetic_dataset(tmp_path / "plain", n_episodes=2, length=10, recovery=(0, 1))
    with pytest.raises(InputError, match="no episode of .* is left for variant 'no_recovery'"):
        run_ablate(plain, tmp_path / "o", tiny_eval_config(), keys=["full", "no_recovery"])
    assert fake_train == []


def test_variants_train_in_parallel_processes(tmp_path, data_dir):
    """workers=2: both variants really train, each in its own spawned process, and a rerun
    finds both finished."""
    from spacedex.config import parse_overrides

    runs = plan_runs(tmp_path, "cpu", ["full", "no_separation"], parse_overrides(TINY_TRAIN), 2)
    out = train_variants(runs, data_dir, progress=False, workers=2)
    assert {k: (v["step"], v["skipped"]) for k, v in out.items()} == {
        "full": (2, False),
        "no_separation": (2, False),
    }
    assert [r.status(data_dir) for r in runs] == ["trained", "trained"]
    assert all((r.train_dir / "latest" / "model.safetensors").is_file() for r in runs)
    again = train_variants(runs, data_dir, progress=False, workers=2)
    assert all(v["skipped"] for v in again.values())


def test_ablate_end_to_end_and_resume(tmp_path, data_dir, monkeypatch):
    """Real training (2 steps per variant) and real trials; the rerun does neither again."""
    trained: list[str] = []
    real_train = train_mod.train

    def counting_train(cfg, data, out, progress=True):
        trained.append(Path(out).name)
        return real_train(cfg, data, out, progress=progress)

    monkeypatch.setattr(train_mod, "train", counting_train)
    ran: list[int] = []
    real_run = runner.TrialWorker.run

    def counting_run(self, spec, video_path):
        ran.append(spec.index)
        return real_run(self, spec, video_path)

    monkeypatch.setattr(runner.TrialWorker, "run", counting_run)
    out = tmp_path / "abl"
    argv = ["--data", str(data_dir), "--out", str(out), "--variants", "full,no_separation",
            "--max-steps", "2", "--seed-set", "smoke-8", "--trials", "2", "--planner", "cpu",
            "--image-size", "32", "--eval-max-steps", "6", "--torch-threads", "1",
            "--no-progress", "--train-set", *TINY_TRAIN]  # fmt: skip
    assert ablate_main(argv) == 0
    assert trained == ["full", "no_separation"] and ran == [0, 1, 0, 1]
    for key in ("full", "no_separation"):
        assert (out / "train" / key / "latest" / "model.safetensors").is_file()
    for name in ("SpaceDex", "w_o_Arm-Hand_Separation"):
        assert (out / "eval" / name / "report.md").is_file()
    text = (out / "ablation.md").read_text()
    assert "| **SpaceDex (Full)** |" in text and "| w/o Arm-Hand Separation |" in text
    assert "Paper SR %" in text and "| Rigid Cuboids |" in text and "`cpu_no_separation`" in text
    row = next(line for line in text.splitlines() if line.startswith("| SpaceDex | `cpu`"))
    assert float(row.split("|")[4]) > 0  # the training table's diffusion loss
    assert float(row.split("|")[5]) > 0  # and samples/s
    result = json.loads((out / "ablation.json").read_text())
    assert result["n_trials"] == 2 and result["methods"] == ["SpaceDex", "w/o Arm-Hand Separation"]
    assert result["training"]["full"]["step"] == 2
    assert json.loads((out / "eval" / "SpaceDex" / "config.json").read_text())["config"][
        "policy"].endswith("train/full")  # fmt: skip

    trained.clear()
    ran.clear()
    assert ablate_main(argv) == 0
    assert trained == [] and ran == []  # nothing left to train or to run

    # Runs made by hand join another report: --reuse the training, --reuse-eval the trials.
    # The rows are the same; nothing is trained or run, and the sources are left as they were.
    hand = {"full": "SpaceDex", "no_separation": "w_o_Arm-Hand_Separation"}
    before = {k: (out / "eval" / v / "trials.jsonl").read_text() for k, v in hand.items()}
    reused = [a for k, v in hand.items() for a in ("--reuse", f"{k}={out / 'train' / k}",
              "--reuse-eval", f"{k}={out / 'eval' / v}")]  # fmt: skip
    out2 = tmp_path / "abl2"
    argv2 = [a if a != str(out) else str(out2) for a in argv]
    assert ablate_main([*argv2, *reused]) == 0
    assert trained == [] and ran == []
    assert json.loads((out2 / "ablation.json").read_text())["tests_vs_reference"] == result[
        "tests_vs_reference"]  # fmt: skip
    adopted = out2 / "eval" / "SpaceDex"
    assert json.loads((adopted / "config.json").read_text())["method"] == "SpaceDex"
    assert "adopted_from" in (adopted / "provenance.jsonl").read_text()
    assert before == {k: (out / "eval" / v / "trials.jsonl").read_text() for k, v in hand.items()}
    assert ablate_main([*argv2, *reused]) == 0 and ran == []  # a rerun does not adopt again

    # Another evaluation setting, or an evaluation without its finished training run: refused
    # before anything trains or runs.
    out3 = tmp_path / "abl3"
    argv3 = [a if a != str(out) else str(out3) for a in argv]
    longer = [a if a != "6" else "7" for a in argv3]  # --eval-max-steps 6 -> 7
    with pytest.raises(InputError, match=r"--reuse-eval full=.*max_steps.*6 there, 7 here"):
        ablate_main([*longer, *reused])
    with pytest.raises(InputError, match="training run .* is not finished"):
        ablate_main([*argv3, "--reuse-eval", f"full={out / 'eval' / 'SpaceDex'}"])
    with pytest.raises(InputError, match="--reuse-eval 'full': expected KEY=DIR"):
        ablate_main([*argv3, "--reuse-eval", "full"])
    assert trained == [] and ran == []
