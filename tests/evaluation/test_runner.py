"""End-to-end evaluation on the real simulator with a tiny random policy (small and short)."""

import json

import pytest
from eval_helpers import tiny_eval_config

import spacedex.evaluation.runner as runner
from spacedex.agent import AgentConfig
from spacedex.errors import InputError
from spacedex.evaluation.cli import main as eval_main
from spacedex.evaluation.compare import compare_main, write_comparison
from spacedex.evaluation.config import STEPS_PER_BLOCKER
from spacedex.evaluation.failures import FAILURE_CLASSES
from spacedex.evaluation.report import build_summary
from spacedex.evaluation.runner import TRIALS_FILE, evaluate, load_records
from spacedex.provenance import PROVENANCE_FILE, cpu_model, log_provenance, read_provenance

REQUIRED = {
    "trial_id", "scene_seed", "object", "category", "layer", "shelf_variant", "chosen_view",
    "subtasks", "success", "failure", "recoveries", "steps", "wall_time_s", "tactile_trace",
}  # fmt: skip


@pytest.fixture
def counted(monkeypatch):
    """Count the trials a worker actually runs."""
    ran: list[int] = []
    original = runner.TrialWorker.run

    def run(self, spec, video_path):
        ran.append(spec.index)
        return original(self, spec, video_path)

    monkeypatch.setattr(runner.TrialWorker, "run", run)
    return ran


def test_evaluate_writes_records_report_and_resumes_after_a_kill(tmp_path, counted):
    out = tmp_path / "ev"
    cfg = tiny_eval_config(trials=3, videos=1)
    summary = evaluate(cfg, out, progress=False)
    assert counted == [0, 1, 2]
    assert summary["n_trials"] == 3 and summary["complete"]
    for name in ("config.json", "results.json", "report.md", TRIALS_FILE):
        assert (out / name).is_file()
    for png in ("success_by_category", "success_by_layer", "failure_breakdown", "tactile_profiles"):
        assert (out / "plots" / f"{png}.png").stat().st_size > 1000
    assert (out / "videos" / "trial_0000.mp4").stat().st_size > 0
    recs = load_records(out)
    assert [r["index"] for r in recs] == [0, 1, 2]
    for r in recs:
        assert set(r) >= REQUIRED
        assert r["failure"] in FAILURE_CLASSES or (r["success"] and r["failure"] is None)
    assert recs[0]["video"] == "videos/trial_0000.mp4" and recs[1]["video"] is None

    report = (out / "report.md").read_text()
    for needle in ("| Object Category | Trials |", "| Rigid Cuboids |", "| **Overall Average** | 3 |",
                   "| Layer | Trials | SR % [95% CI]", "| Failure class | Count |", "tactile"):  # fmt: skip
        assert needle in report
    results = json.loads((out / "results.json").read_text())
    assert results["overall"]["trials"] == 3 and len(results["overall"]["ci95"]) == 2

    # Simulated kill: keep the first record, leave a torn half line behind.
    lines = (out / TRIALS_FILE).read_text().splitlines(keepends=True)
    (out / TRIALS_FILE).write_text(lines[0] + lines[1][: len(lines[1]) // 2])
    counted.clear()
    summary2 = evaluate(cfg, out, progress=False)
    assert counted == [1, 2]  # only the missing trials ran
    assert summary2["n_trials"] == 3
    again = load_records(out)
    assert [r["trial_id"] for r in again] == [r["trial_id"] for r in recs]
    # Same seed, same trial: the rerun reproduces the scene and the outcome.
    for a, b in zip(recs, again, strict=True):
        assert (a["object"], a["chosen_view"], a["success"], a["failure"], a["steps"]) == (
            b["object"], b["chosen_view"], b["success"], b["failure"], b["steps"])  # fmt: skip
    counted.clear()
    evaluate(cfg, out, progress=False)
    assert counted == []  # nothing left to run
    # One provenance record per start that ran trials: the first run and the resume.
    starts = read_provenance(out)
    assert len(starts) == 2 and all(r["cpu"] and r["mujoco"] for r in starts)
    assert json.loads((out / "results.json").read_text())["provenance"] == starts
    assert "- ran on: " in (out / "report.md").read_text()


def test_a_finished_run_lists_its_trials_in_order_one_line_each(tmp_path, counted):
    out = tmp_path / "ev"
    cfg = tiny_eval_config(trials=2)
    evaluate(cfg, out, progress=False)
    first, second = (out / TRIALS_FILE).read_text().splitlines(keepends=True)
    # As workers leave it: out of order, and trial 0 recorded twice (an error, then its retry).
    errored = json.dumps({**json.loads(first), "success": False, "failure": "error"}) + "\n"
    (out / TRIALS_FILE).write_text(errored + second + first)
    counted.clear()
    evaluate(cfg, out, progress=False)
    assert counted == []
    lines = [json.loads(x) for x in (out / TRIALS_FILE).read_text().splitlines()]
    assert [r["index"] for r in lines] == [0, 1]
    assert lines[0] == json.loads(first)


def test_resume_refuses_different_settings(tmp_path):
    out = tmp_path / "ev"
    evaluate(tiny_eval_config(trials=1), out, progress=False)
    with pytest.raises(InputError, match=r"different settings \(config fields \['max_steps'\]"):
        evaluate(tiny_eval_config(trials=1, max_steps=13), out, progress=False)


def test_trial_budget_is_the_benchmarks_not_the_agents():
    longer = tiny_eval_config(agent=AgentConfig(planner="cpu", remove_max_steps=200))
    assert longer.sim_config().steps_per_blocker == STEPS_PER_BLOCKER
    assert tiny_eval_config(steps_per_blocker=40).sim_config().steps_per_blocker == 40


def test_resume_reads_a_directory_written_before_steps_per_blocker(tmp_path, counted):
    out = tmp_path / "ev"
    evaluate(tiny_eval_config(trials=1), out, progress=False)
    path = out / "config.json"
    old = json.loads(path.read_text())
    del old["identity"]["steps_per_blocker"]  # as written before the field existed
    path.write_text(json.dumps(old))
    counted.clear()
    evaluate(tiny_eval_config(trials=1), out, progress=False)
    assert counted == []
    # Then each blocker added the agent's removal limit: a changed one meant another budget.
    old["identity"]["agent"]["remove_max_steps"] = 200
    path.write_text(json.dumps(old))
    with pytest.raises(InputError, match=r"\['agent', 'steps_per_blocker'\]"):
        evaluate(tiny_eval_config(trials=1), out, progress=False)


def test_cli_and_compare(tmp_path, capsys):
    args = ["--policy", "random:cpu", "--planner", "cpu", "--seed-set", "smoke-8", "--trials", "1",
            "--image-size", "32", "--max-steps", "8", "--no-progress", "--torch-threads", "1"]  # fmt: skip
    from eval_helpers import TINY_POLICY

    for k, v in TINY_POLICY.items():
        args += ["--policy-set", f"{k}={v}"]
    assert eval_main([*args, "--out", str(tmp_path / "a"), "--method", "tiny-a"]) == 0
    assert (
        eval_main(
            [
                *args,
                "--out",
                str(tmp_path / "b"),
                "--method",
                "tiny-b",
                "--policy-set",
                "init_seed=1",
            ]
        )
        == 0
    )
    assert '"success_rate"' in capsys.readouterr().out
    assert (
        compare_main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "cmp")])
        == 0
    )
    text = (tmp_path / "cmp" / "compare.md").read_text()
    assert "tiny-a (ref)" in text and "McNemar" in text and "| tiny-b |" in text
    assert (tmp_path / "cmp" / "success_by_category.png").is_file()


def _fake_run(tmp_path, name, ids, outcomes, contact=None):
    """A results.json built by the real summariser from hand-made records; with ``contact``
    ([robot body, shelf part]) every failure is a shelf collision there."""
    fail = "shelf_collision" if contact else "no_grasp"
    recs = [
        {"trial_id": t, "index": i, "success": o, "failure": None if o else fail,
         "category": "cuboid", "layer": 1, "shelf_variant": "oak_plain", "occluded": False,
         "recoveries": [], "n_recoveries": 0, "chosen_view": "front", "steps": 10,
         "wall_time_s": 1.0, "policy_s": 0.1, "planner_s": 0.01,
         "collision_contact": None if o else contact}
        for i, (t, o) in enumerate(zip(ids, outcomes, strict=True))
    ]  # fmt: skip
    s = build_summary(recs, name, "custom", ids)
    d = tmp_path / name
    d.mkdir()
    (d / "results.json").write_text(json.dumps(s))
    (d / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return d


def test_compare_tallies_each_runs_shelf_collisions_by_place(tmp_path):
    ids = [f"unseen/{i}/cuboid/L1/oak_plain" for i in range(10)]
    a = _fake_run(tmp_path, "level", ids, [i < 4 for i in range(10)], ["index_3", "lip1"])
    b = _fake_run(tmp_path, "raised", ids, [i < 7 for i in range(10)], ["arm_link6", "board2"])
    # A results.json written before collision_places existed: compare rebuilds it from trials.
    old = json.loads((b / "results.json").read_text())
    del old["collision_places"]
    (b / "results.json").write_text(json.dumps(old))
    _, text = write_comparison([a, b], None)
    assert "| Struck | level | raised |" in text
    assert "| own lip | 6 / 0 / 0 | 0 / 0 / 0 |" in text
    assert "| ceiling | 0 / 0 / 0 | 0 / 0 / 3 |" in text
    assert "| all | 6 | 3 |" in text


def test_occluded_trials_are_split_by_the_subtask_they_ended_in():
    from spacedex.evaluation.report import blocked_stages

    def rec(success, *outcomes, occluded=True):
        subs = [{"outcome": o} for o in outcomes]
        return {"success": success, "occluded": occluded, "subtasks": subs}

    recs = [
        rec(True, "done", "success"),
        rec(False, "not_removed", "skipped"),
        rec(False, "done", "failed", "skipped"),  # the second of two blockers
        rec(False, "done", "failed"),
        rec(False, "failed"),  # the planner saw no blocker
        rec(False),  # no plan
        rec(False, "failed", occluded=False),  # not counted
    ]
    assert blocked_stages(recs) == {
        "success": 1, "no plan": 1, "removing a blocker": 2, "target after removal": 1,
        "target, no removal planned": 1,
    }  # fmt: skip


def test_targets_disturbed_by_a_removal_are_counted_apart():
    from spacedex.evaluation.report import disturbed_targets

    def rec(success, moved=None, tipped=None, at_aside=(None, None), category="cuboid"):
        return {"success": success, "target_moved_m": moved, "target_tipped_deg": tipped,
                "target_moved_at_aside_m": at_aside[0], "target_tipped_at_aside_deg": at_aside[1],
                "category": category}  # fmt: skip

    recs = [
        rec(True, 0.005, 2.0, (0.001, 0.5)),
        rec(False, 0.004, 1.0),
        rec(False, 0.15, 90.0, (0.12, 85.0)),  # knocked over by the blocker's grasp
        rec(True, 0.03, 5.0, (0.002, 1.0)),  # pushed 3 cm by the carry, still grasped
        rec(False, 0.001, 45.0),  # tipped in place, no place-aside (the blocker was abandoned)
        rec(True, 0.05, 120.0, (0.05, 120.0), "spherical"),  # a rolled fruit: not toppled
        rec(False),  # unblocked, or its grasp never began
        {"success": True, "target_moved_m": 0.2, "target_tipped_deg": 0.0},  # before the split
        {"success": True},  # a record from before the fields
    ]
    assert disturbed_targets(recs) == {
        "grasp_began": 7, "disturbed": 5, "toppled": 2, "toppled_succeeded": 0,
        "disturbed_by_grasp": 2, "disturbed_after_grasp": 1, "disturbed_succeeded": 3,
        "undisturbed_succeeded": 1,
    }  # fmt: skip


def test_compare_paired_significance_and_refuses_mismatched_seeds(tmp_path):
    ids = [f"unseen/{i}/cuboid/L1/oak_plain" for i in range(30)]
    a = _fake_run(tmp_path, "base", ids, [i < 10 for i in range(30)])
    b = _fake_run(tmp_path, "ours", ids, [i < 22 for i in range(30)])
    result, text = write_comparison([a, b], tmp_path / "cmp")
    t = result["tests_vs_reference"]["ours"]
    assert (t["a_only"], t["b_only"]) == (0, 12)
    assert t["significant"] and t["p_value"] == pytest.approx(2 / 2**12)
    assert "| ours | 73.3 | +40.0 |" in text

    other = _fake_run(tmp_path, "other", [i.replace("unseen/", "train/") for i in ids], [True] * 30)
    with pytest.raises(InputError, match="trial seeds differ"):
        write_comparison([a, other], None)
    assert result["machine_differences"] == [] and "Not run on the same machine" not in text
    with pytest.raises(InputError, match="at least two"):
        write_comparison([a], None)


def test_compare_warns_when_the_runs_ran_on_different_cpus(tmp_path):
    ids = [f"unseen/{i}/cuboid/L1/oak_plain" for i in range(4)]
    a = _fake_run(tmp_path, "here", ids, [True, False, True, False])
    b = _fake_run(tmp_path, "there", ids, [True, True, False, False])
    log_provenance(a)
    log_provenance(b)
    lines = (b / PROVENANCE_FILE).read_text().replace(cpu_model(), "Some Other CPU")
    (b / PROVENANCE_FILE).write_text(lines)
    result, text = write_comparison([a, b], None)
    (line,) = result["machine_differences"]
    assert line == f"cpu differs (here: {cpu_model()}; there: Some Other CPU)"
    assert "**Not run on the same machine**" in text and line in text


@pytest.mark.slow
def test_two_workers_match_one(tmp_path):
    one = evaluate(tiny_eval_config(trials=2), tmp_path / "one", progress=False)
    two = evaluate(tiny_eval_config(trials=2, workers=2), tmp_path / "two", progress=False)
    assert one["outcomes"] == two["outcomes"]
    a = [(r["steps"], r["failure"]) for r in load_records(tmp_path / "one")]
    b = [(r["steps"], r["failure"]) for r in load_records(tmp_path / "two")]
    assert a == b


def test_ablation_runner_writes_table_iv(tmp_path):
    from spacedex.evaluation import run_ablation

    base = tiny_eval_config(trials=1, max_steps=6)
    result = run_ablation(
        {"full": "random:cpu", "w/o thing": "random:cpu"}, base, tmp_path, progress=False
    )
    text = (tmp_path / "ablation.md").read_text()
    assert "| Model Variant | SR % [95% CI] | Relative Drop (pp) |" in text
    assert "| **full (Full)** |" in text and "| w/o thing |" in text
    assert result["n_trials"] == 1 and (tmp_path / "full" / "report.md").is_file()
    assert (tmp_path / "w_o_thing" / "results.json").is_file()


def test_report_says_how_often_the_shelf_guard_acted(tmp_path):
    from spacedex.agent import AgentConfig
    from spacedex.evaluation.report import render_report

    ids = [f"unseen/{i}/cuboid/L1/oak_plain" for i in range(4)]
    recs = [
        {"trial_id": t, "index": i, "success": False, "failure": "no_grasp", "category": "cuboid",
         "layer": 1, "shelf_variant": "oak_plain", "occluded": False, "recoveries": [],
         "n_recoveries": 0, "chosen_view": "front", "steps": 10, "guarded_steps": i,
         "wall_time_s": 1.0, "policy_s": 0.1, "planner_s": 0.01}
        for i, t in enumerate(ids)
    ]  # fmt: skip
    s = build_summary(recs, "guarded", "custom", ids)
    assert (s["guarded_steps"], s["total_steps"]) == (6, 40)
    cfg = {"policy": "p", "planner": "sim", "image_size": 32, "max_steps": 10}
    on = AgentConfig(shelf_guard=True).to_dict()
    text = render_report(s, {**cfg, "agent": on}, {}, {}, [])
    assert "shelf guard on (clearance 0.006 m" in text and "6 of 40 steps (15.0 %)" in text
    off = render_report(s, {**cfg, "agent": AgentConfig().to_dict()}, {}, {}, [])
    assert "shelf guard" not in off


def test_lift_holds_count_removals_targets_and_the_targets_then_grasped():
    from spacedex.evaluation.report import lift_holds

    def rec(success, *held):
        return {"success": success, "subtasks": [{"lift_held_from": h} for h in held]}

    recs = [
        rec(True, 40),
        rec(False, 12, 90),
        rec(True, None, 75),
        rec(False, None),
        {"success": False},
    ]
    assert lift_holds(recs) == {"removals": 1, "targets": 3, "targets_grasped": 2}


def test_report_counts_targets_the_removals_disturbed():
    from spacedex.evaluation.report import render_report

    ids = [f"unseen/{i}/cuboid/L1/oak_plain" for i in range(3)]
    moved = [(0.004, 1.0), (0.12, 88.0), None]  # untouched, knocked over, unblocked
    recs = [
        {"trial_id": t, "index": i, "success": i == 0, "failure": None if i == 0 else "no_grasp",
         "category": "cuboid", "layer": 1, "shelf_variant": "oak_plain", "occluded": m is not None,
         "subtasks": [{"outcome": "done"}, {"outcome": "failed"}] if m else [],
         "recoveries": [], "n_recoveries": 0, "chosen_view": "front", "steps": 10,
         "wall_time_s": 1.0, "policy_s": 0.1, "planner_s": 0.01,
         "target_moved_m": m and m[0], "target_tipped_deg": m and m[1]}
        for i, (t, m) in enumerate(zip(ids, moved, strict=True))
    ]  # fmt: skip
    s = build_summary(recs, "m", "custom", ids)
    assert s["disturbed_targets"]["disturbed"] == 1
    by = s["shelf_by_occlusion"]["oak_plain"]
    assert (by["unoccluded"]["successes"], by["unoccluded"]["trials"]) == (0, 1)
    assert (by["occluded"]["successes"], by["occluded"]["trials"]) == (1, 2)
    cfg = {"policy": "p", "planner": "sim", "image_size": 32, "max_steps": 10, "agent": {}}
    text = render_report(s, cfg, {}, {}, [])
    assert "| `oak_plain` | 0 / 1 | 1 / 2 |" in text
    assert "whose target's grasp began" in text and "in 1 (0 grasped); 1 of the other 1" in text
    assert "first place-aside" not in text  # these records carry no split
    assert "1 of the disturbed lay toppled (tipped past 30°, fruit aside; 0 grasped)" in text
    recs[1] |= {"target_moved_at_aside_m": 0.1, "target_tipped_at_aside_deg": 80.0}
    text = render_report(build_summary(recs, "m", "custom", ids), cfg, {}, {}, [])
    assert "Of the disturbed, 1 already were when the first place-aside began" in text


def test_the_report_counts_the_scripted_motions_of_the_removals():
    from spacedex.evaluation.report import scripted_motions

    def rec(*subs):
        return {"subtasks": [{"outcome": o, "scripted_steps": n} for o, n in subs]}

    recs = [
        rec(("done", 110), ("success", 0)),
        rec(("done_at_limit", 130), ("not_removed", 50), ("failed", 0)),
        rec(("aside_failed", 30), ("failed", 0)),  # the trial ended during the carry
        rec(("success", 0)),  # unblocked: nothing scripted
    ]
    assert scripted_motions(recs) == {
        "place_aside": {"n": 3, "mean_steps": pytest.approx(90.0)},
        "retreat": {"n": 1, "mean_steps": 50.0},
    }
    from spacedex.evaluation.report import _scripted_lines

    assert _scripted_lines({"scripted_motions": scripted_motions(recs)}) == [
        "- scripted motions in the removals: 3 place-asides, mean 90 control steps; "
        "1 retreats, mean 50 control steps"
    ]
    del recs[0]["subtasks"][0]["scripted_steps"]  # a record from before the count
    assert scripted_motions(recs) is None and _scripted_lines({"scripted_motions": None}) == []
