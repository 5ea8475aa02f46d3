"""spacedex diff-runs: datasets, checkpoints and evaluations compared, and reproduce dirs by stage."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

sys.path.insert(0, str(Path(__file__).resolve().parent / "data"))
from data_helpers import episode_meta, synthetic_episode, write_synthetic_dataset  # noqa: E402

from spacedex.data import DatasetWriter  # noqa: E402
from spacedex.errors import InputError  # noqa: E402
from spacedex.rundiff import diff_datasets, diff_evaluations, diff_runs, diff_weights, main  # noqa: E402


def _checkpoint(d: Path, scale: float = 1.0, config: dict | None = None) -> Path:
    d.mkdir(parents=True)
    g = torch.Generator().manual_seed(0)
    w = {"dit.w": torch.randn(4, 3, generator=g), "head.b": torch.zeros(3)}
    w["dit.w"][0, 0] *= scale
    save_file(w, str(d / "model.safetensors"))
    (d / "config.json").write_text(json.dumps(config or {"preset": "cpu"}))
    return d


def _record(i: int, success: bool = True, steps: int = 100, wall: float = 1.0) -> dict:
    return {
        "trial_id": f"unseen/{i}", "method": "SpaceDex", "success": success, "steps": steps,
        "wall_time_s": wall, "planner_s": wall / 10, "policy_s": wall / 2,
        "recoveries": [{"kind": "relocate", "trigger": {"planner_s": wall, "force": 1.0}}],
    }  # fmt: skip


def _evaluation(d: Path, records: list[dict]) -> Path:
    d.mkdir(parents=True)
    (d / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return d


def test_same_datasets_and_where_one_differs(tmp_path) -> None:
    a = write_synthetic_dataset(tmp_path / "a", n_episodes=3, length=6)
    assert diff_datasets(a, write_synthetic_dataset(tmp_path / "b", n_episodes=3, length=6))["same"]
    with DatasetWriter(tmp_path / "c", image_size=32, control_hz=20.0) as w:
        for i in range(3):
            ep = synthetic_episode(6 + i, 32, seed=i, view=i % 3)
            if i == 1:
                ep["action"][2, 5] += 1e-6  # one number of episode 1
            w.add_episode(ep, episode_meta(i))
    d = diff_datasets(a, tmp_path / "c")
    assert not d["same"]
    assert d["arrays_differ"] == {"action": {"episodes": 1, "first": 1}}
    assert d["records_differ"] == [] and d["lengths_differ"] == []


def test_a_longer_episode_does_not_shift_the_rest(tmp_path) -> None:
    a = write_synthetic_dataset(tmp_path / "a", n_episodes=3, length=6)
    with DatasetWriter(tmp_path / "b", image_size=32, control_hz=20.0) as w:
        for i in range(3):
            ep = synthetic_episode(6 + i, 32, seed=i, view=i % 3)
            if i == 0:
                ep = {k: v[:-1] for k, v in ep.items()}  # episode 0 one frame shorter
            w.add_episode(ep, episode_meta(i))
    d = diff_datasets(a, tmp_path / "b")
    assert d["lengths_differ"] == [0] and d["arrays_differ"] == {}


def test_dataset_counts_and_records_differ(tmp_path) -> None:
    a = write_synthetic_dataset(tmp_path / "a", n_episodes=3, length=6)
    short = diff_datasets(a, write_synthetic_dataset(tmp_path / "b", n_episodes=2, length=6))
    assert not short["same"] and short["episodes"] == [3, 2] and not short["arrays_differ"]
    failed = write_synthetic_dataset(tmp_path / "c", n_episodes=3, length=6, failures=(2,))
    assert diff_datasets(a, failed)["records_differ"] == [2]


def test_checkpoints_bit_for_bit(tmp_path) -> None:
    a = _checkpoint(tmp_path / "a")
    assert diff_weights(a, _checkpoint(tmp_path / "b"))["same"]
    d = diff_weights(a, _checkpoint(tmp_path / "c", scale=1.5))
    assert not d["same"] and d["config_same"] and d["tensors_differ"] == 1
    w00 = load_file(str(a / "model.safetensors"))["dit.w"][0, 0].item()
    assert d["first_differing"] == "dit.w" and d["max_abs_diff"] == pytest.approx(0.5 * abs(w00))
    assert not diff_weights(a, _checkpoint(tmp_path / "e", config={"preset": "paper"}))["same"]
    with pytest.raises(InputError, match="is not a checkpoint"):
        diff_weights(a, tmp_path)


def test_evaluations_ignore_wall_clock_and_name_flips(tmp_path) -> None:
    a = _evaluation(tmp_path / "a", [_record(0), _record(1, success=False)])
    slower = [_record(0, wall=9.0) | {"method": "SpaceDex-rerun"}, _record(1, False, wall=3.0)]
    assert diff_evaluations(a, _evaluation(tmp_path / "b", slower))["same"]
    d = diff_evaluations(a, _evaluation(tmp_path / "c", [_record(0), _record(1, True, steps=90)]))
    assert not d["same"] and d["trials_differ"] == 1 and d["first_differing"] == "unseen/1"
    assert d["fields_differ"] == {"steps": 1, "success": 1}
    assert d["success_flips"] == [{"trial_id": "unseen/1", "a": False, "b": True}]
    assert d["successes"] == [1, 2]
    missing = diff_evaluations(a, _evaluation(tmp_path / "e", [_record(0)]))
    assert not missing["same"] and missing["only_in_one"] == ["unseen/1"]


def _run(root: Path, steps: int = 100, with_eval: bool = True) -> Path:
    write_synthetic_dataset(root / "data", n_episodes=2, length=6)
    _checkpoint(root / "train" / "full" / "latest")
    if with_eval:
        _evaluation(root / "eval" / "SpaceDex", [_record(0, steps=steps)])
    return root


def test_reproduce_dirs_stage_by_stage_and_exit_codes(tmp_path, capsys) -> None:
    a, b = _run(tmp_path / "a"), _run(tmp_path / "b")
    assert main([str(a), str(b), "--no-progress", "--json", str(tmp_path / "d.json")]) == 0
    out = capsys.readouterr().out
    assert "data   dataset: same" in out and "train  full: same" in out and out.endswith("same\n")
    saved = json.loads((tmp_path / "d.json").read_text())
    assert saved["same"] and list(saved["stages"]) == ["data", "train", "eval"]

    c = _run(tmp_path / "c", steps=99)
    assert main([str(a), str(c), "--no-progress"]) == 1
    assert "eval   SpaceDex: differ" in capsys.readouterr().out
    assert main([str(a), str(c), "--no-progress", "--stages", "data,train"]) == 0

    partial = diff_runs(a, _run(tmp_path / "e", with_eval=False))
    assert not partial["same"] and partial["unpaired"] == {"eval": {"a": ["SpaceDex"], "b": []}}


def test_bad_inputs_are_named(tmp_path, capsys) -> None:
    run = _run(tmp_path / "a")
    assert main([str(run), str(run / "eval" / "SpaceDex")]) == 2
    assert "compare like with like" in capsys.readouterr().err
    assert main([str(run), str(tmp_path / "nothing")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert main([str(run), str(run), "--stages", "data,plots"]) == 2
    assert "unknown ['plots']" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no run"):
        diff_runs(run, tmp_path / "empty")


def test_a_fingerprint_stands_in_for_its_run(tmp_path, capsys) -> None:
    a, c = _run(tmp_path / "a"), _run(tmp_path / "c", steps=99)
    fp = tmp_path / "a.fingerprint.json"
    assert main([str(a), "--fingerprint", str(fp), "--no-progress"]) == 0
    assert json.loads(fp.read_text())["format"] == "spacedex-run-fingerprint/1"
    (tmp_path / "a" / "eval" / "SpaceDex" / "trials.jsonl").unlink()  # the reference is gone
    # Against the fingerprint, a rerun is judged as against the directory it came from.
    assert main([str(fp), str(_run(tmp_path / "b")), "--no-progress"]) == 0
    d = diff_runs(fp, c)
    assert d["stages"]["data"]["dataset"]["same"] and d["stages"]["train"]["full"]["same"]
    e = d["stages"]["eval"]["SpaceDex"]
    assert not d["same"] and e["fields_differ"] == {"steps": 1} and e["successes"] == [1, 1]
    assert diff_runs(c, fp)["stages"]["eval"]["SpaceDex"]["first_differing"] == "unseen/0"
    # A checkpoint's fingerprint: which tensors differ, not by how much (its weights are not at hand).
    ck = tmp_path / "ck.json"
    assert main([str(_checkpoint(tmp_path / "k1")), "--fingerprint", str(ck)]) == 0
    w = diff_runs(ck, _checkpoint(tmp_path / "k2", scale=2.0))["stages"]["train"]["k1"]
    assert w["tensors_differ"] == 1 and w["max_abs_diff"] is None
    capsys.readouterr()
    assert main([str(ck), str(_checkpoint(tmp_path / "k3", scale=2.0))]) == 1
    assert "1 of 2 tensors (first dit.w)\n" in capsys.readouterr().out


def test_bad_fingerprints_are_named(tmp_path, capsys) -> None:
    run = _run(tmp_path / "a")
    (tmp_path / "x.json").write_text('{"format": "something-else"}')
    assert main([str(tmp_path / "x.json"), str(run)]) == 2
    assert "is not a run fingerprint: format 'something-else'" in capsys.readouterr().err
    (tmp_path / "y.json").write_text("not json")
    assert main([str(tmp_path / "y.json"), str(run)]) == 2
    assert "neither a run directory nor a fingerprint" in capsys.readouterr().err
    assert main([str(run)]) == 2
    assert "--fingerprint FILE" in capsys.readouterr().err
    fp = tmp_path / "fp.json"
    assert main([str(run / "eval" / "SpaceDex"), "--fingerprint", str(fp)]) == 0
    assert main([str(fp), str(run)]) == 2
    assert "is an evaluation but" in capsys.readouterr().err


def test_the_machines_each_side_ran_on_are_named_and_kept_in_fingerprints(tmp_path, capsys) -> None:
    zen3 = {"cpu": "AMD EPYC", "cpu_id": "AuthenticAMD family 25 model 1 stepping 1", "torch": "2.13.0"}  # fmt: skip
    zen4 = {**zen3, "cpu_id": "AuthenticAMD family 25 model 17 stepping 1", "host": "ignored"}
    a = _evaluation(tmp_path / "a", [_record(0), _record(1)])
    b = _evaluation(tmp_path / "b", [_record(0), _record(1, steps=101)])
    (a / "provenance.jsonl").write_text(json.dumps(zen3) + "\n")
    (b / "provenance.jsonl").write_text(json.dumps(zen4) + "\n")
    fp = tmp_path / "a.json"
    assert main([str(a), "--fingerprint", str(fp)]) == 0
    assert json.loads(fp.read_text())["stages"]["eval"]["a"]["ran_on"] == [zen3]
    capsys.readouterr()
    assert main([str(fp), str(b)]) == 1
    out = capsys.readouterr().out
    assert "made on other machines: cpu_id differs (A: AuthenticAMD family 25 model 1 stepping 1; B: AuthenticAMD family 25 model 17" in out  # fmt: skip
    # The same machine, or a side that recorded nothing (an older fingerprint): nothing is said.
    (b / "provenance.jsonl").write_text(json.dumps(zen3) + "\n")
    assert diff_runs(fp, b)["stages"]["eval"]["a"]["machine_differences"] == []
    (b / "provenance.jsonl").unlink()
    assert diff_runs(a, b)["stages"]["eval"]["a"]["machine_differences"] == []
