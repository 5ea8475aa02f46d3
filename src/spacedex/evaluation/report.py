"""``results.json`` and ``report.md`` for one evaluation directory, plus its plots.

report.md sections: success by category in Table II's layout (every rate with its 95% Wilson
interval), success by layer (Sec. IV-D: the height gradient and what fails where), failure
breakdown by class (definitions in failures.py), occluded vs unoccluded scenes, recoveries,
effort (steps, time), the tactile figure's trials, videos.

Trials whose outcome is ``error`` (they raised, or the planner's back-end was down) are in no
number here but ``n_errors`` and ``errors``: a rate is over the other trials, and the report
says so at the top.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from spacedex.agent import REMOVED
from spacedex.evaluation.config import upgrade_identity
from spacedex.evaluation.failures import ERROR, FAILURE_CLASSES
from spacedex.evaluation.metrics import Rate, group_rates, mean_or_nan, rate
from spacedex.evaluation.plan_score import planner_faults
from spacedex.evaluation.plan_score import report_lines as plan_score_lines
from spacedex.evaluation.plan_score import summarise as summarise_plan_scores
from spacedex.evaluation.plots import (
    CATEGORY_LABELS,
    CATEGORY_ORDER,
    plot_failure_breakdown,
    plot_success_by_category,
    plot_success_by_layer,
    plot_tactile_profiles,
)
from spacedex.evaluation.seeds import describe_seed_set, seed_set_role
from spacedex.io import atomic_write_json, atomic_write_text
from spacedex.provenance import machine_differences, read_provenance

LAYERS = (1, 2, 3)


def _rates(d: dict[Any, Rate]) -> dict[str, dict]:
    return {str(k): v.to_dict() for k, v in d.items()}


def robot_part(body: str) -> str:
    """The arm, the palm or the fingers, from a robot body name (``spacedex.sim.robot``)."""
    if body == "hand":
        return "palm"
    return "arm" if body.startswith("arm_") or body == "world" else "fingers"


def collision_contacts(records: Sequence[dict]) -> dict[str, int]:
    """ "robot part / shelf part" -> shelf-collision trials it ended, most frequent first."""
    pairs = Counter(
        f"{robot_part(c[0])} / {c[1]}"
        for r in records
        if (c := r.get("collision_contact")) is not None
    )
    return dict(pairs.most_common())


# Shelf parts named relative to the target's layer (``spacedex.sim.shelf`` geom names).
SHELF_PLACES = (
    "own lip", "own board", "ceiling", "wall or divider", "another lip", "another board",
    "back or leg",
)  # fmt: skip
ROBOT_PARTS = ("fingers", "palm", "arm")


def shelf_place(part: str, layer: int) -> str:
    """What a struck shelf part is to a target on ``layer``: its own lip or board (the floor it
    rests on), the ceiling (the board above, ``top`` over layer 3), a wall or divider, or
    another layer's lip or board."""
    if part.startswith("lip"):
        return "own lip" if part == f"lip{layer}" else "another lip"
    if part == f"board{layer}":
        return "own board"
    if part == f"board{layer + 1}" or (part == "top" and layer == LAYERS[-1]):
        return "ceiling"
    if part.startswith(("board", "top")):
        return "another board"
    if part.startswith(("wall", "divider")):
        return "wall or divider"
    return "back or leg"


def collision_places(records: Sequence[dict]) -> dict[str, dict[str, int]]:
    """Shelf-collision trials by ``shelf_place`` of the part struck and the robot part that
    struck it: {place: {"fingers", "palm", "arm": trials}}, places in SHELF_PLACES order."""
    out = {place: dict.fromkeys(ROBOT_PARTS, 0) for place in SHELF_PLACES}
    for r in records:
        if (c := r.get("collision_contact")) is not None:
            out[shelf_place(c[1], int(r["layer"]))][robot_part(c[0])] += 1
    return out


def lift_holds(records: Sequence[dict]) -> dict[str, int]:
    """How often the agent held a lift's command: removals, targets, and targets then grasped."""

    def held(sub: dict) -> bool:
        return sub.get("lift_held_from") is not None

    targets = [r for r in records if r.get("subtasks") and held(r["subtasks"][-1])]
    return {
        "removals": sum(held(x) for r in records for x in r.get("subtasks", [])[:-1]),
        "targets": len(targets),
        "targets_grasped": sum(bool(r["success"]) for r in targets),
    }


def scripted_motions(records: Sequence[dict]) -> dict[str, dict[str, float]] | None:
    """The agent's scripted motions in the removals: place-asides and retreats, how many and
    their mean control steps (out of the trial's budget); None for records written before
    sub-tasks counted them (2026-12-21)."""
    subs = [x for r in records for x in r.get("subtasks", [])[:-1]]
    if not subs or any("scripted_steps" not in x for x in subs):
        return None
    kinds = {
        "place_aside": (*REMOVED, "aside_failed"),
        "retreat": ("not_removed", "retreat_failed"),
    }
    out = {}
    for kind, outcomes in kinds.items():
        steps = [x["scripted_steps"] for x in subs if x["outcome"] in outcomes]
        out[kind] = {"n": len(steps), "mean_steps": mean_or_nan(steps)}
    return out


# Where an occluded trial ended: the agent runs one sub-task per planned blocker, then the target.
BLOCKED_STAGES = (
    "success", "no plan", "removing a blocker", "target after removal", "target, no removal planned",
)  # fmt: skip


def blocked_stages(records: Sequence[dict]) -> dict[str, int]:
    """Occluded trials by the sub-task they ended in (a removal, or the target's grasp)."""
    out = dict.fromkeys(BLOCKED_STAGES, 0)
    for r in records:
        if not r.get("occluded"):
            continue
        subs = r.get("subtasks") or []
        if r["success"]:
            stage = "success"
        elif not subs:
            stage = "no plan"
        elif any(s["outcome"] not in REMOVED for s in subs[:-1]):
            stage = "removing a blocker"
        elif len(subs) > 1:
            stage = "target after removal"
        else:
            stage = "target, no removal planned"
        out[stage] += 1
    return out


# A target the removals moved this far (m) or tipped this much (degrees) before its grasp began.
DISTURBED_MOVE_M, DISTURBED_TIP_DEG = 0.02, 30.0


def _disturbed(moved: float | None, tipped: float | None) -> bool:
    return moved is not None and (moved > DISTURBED_MOVE_M or tipped > DISTURBED_TIP_DEG)


def disturbed_targets(records: Sequence[dict]) -> dict[str, int]:
    """Blocked trials whose target's grasp began, by whether the removals had disturbed it;
    the disturbed ones by whether the blocker's grasp had already done it when the first
    place-aside began (``by_grasp``) or the carry and the way home did (``after_grasp``).
    Records written before 2026-12-20 (2026-12-21 for the split) count in neither."""
    began = [r for r in records if r.get("target_moved_m") is not None]
    hit = [r for r in began if _disturbed(r["target_moved_m"], r["target_tipped_deg"])]
    split = [r for r in hit if r.get("target_moved_at_aside_m") is not None]
    by_grasp = sum(
        _disturbed(r["target_moved_at_aside_m"], r["target_tipped_at_aside_deg"]) for r in split
    )
    grasped = sum(bool(r["success"]) for r in hit)
    # Tipped and not round: a start whose grasp no demo of an upright target shows.
    toppled = [
        r
        for r in hit
        if r["target_tipped_deg"] > DISTURBED_TIP_DEG and r["category"] != "spherical"
    ]
    return {
        "grasp_began": len(began),
        "disturbed": len(hit),
        "toppled": len(toppled),
        "toppled_succeeded": sum(bool(r["success"]) for r in toppled),
        "disturbed_by_grasp": by_grasp,
        "disturbed_after_grasp": len(split) - by_grasp,
        "disturbed_succeeded": grasped,
        "undisturbed_succeeded": sum(bool(r["success"]) for r in began) - grasped,
    }


def build_summary(
    records: Sequence[dict], method: str, seed_set: str, planned: Sequence[str]
) -> dict[str, Any]:
    """Every number the report shows, JSON-ready; ``records`` ordered by trial index.
    ``n_trials`` counts every record, ``error`` ones too; every rate leaves those out."""
    errored = [r for r in records if r["failure"] == ERROR]
    recs = [r for r in records if r["failure"] != ERROR]
    failures = Counter(r["failure"] for r in recs if not r["success"])
    variants = sorted({r["shelf_variant"] for r in recs})
    rec_kinds = Counter(x["kind"] for r in recs for x in r["recoveries"])
    with_rec = [r for r in recs if r["n_recoveries"] > 0]
    wall = sum(r["wall_time_s"] for r in recs)
    return {
        "method": method,
        "seed_set": seed_set,
        "seed_set_role": seed_set_role(seed_set, len(planned)),
        # The simulator's truth the agent used (spacedex.agent.oracles); records made before
        # the boundary have no field and used every oracle of their day.
        "oracles": sorted({o for r in recs for o in (r.get("oracles") or ["(all: pre-boundary)"])}),
        "n_trials": len(records),
        "n_errors": len(errored),
        "n_planned": len(planned),
        "complete": len(records) == len(planned),
        "overall": rate(r["success"] for r in recs).to_dict(),
        "per_category": _rates(group_rates(recs, "category", CATEGORY_ORDER)),
        "per_layer": _rates(group_rates(recs, "layer", LAYERS)),
        "per_shelf_variant": _rates(group_rates(recs, "shelf_variant", variants)),
        "shelf_by_occlusion": {
            v: {
                k: rate(
                    r["success"] for r in recs if r["shelf_variant"] == v and r["occluded"] is occ
                ).to_dict()
                for k, occ in (("unoccluded", False), ("occluded", True))
            }
            for v in variants
        },  # fmt: skip
        "occlusion": {
            "occluded": rate(r["success"] for r in recs if r["occluded"]).to_dict(),
            "unoccluded": rate(r["success"] for r in recs if r["occluded"] is False).to_dict(),
        },
        "occluded_ended_in": blocked_stages(recs),
        "disturbed_targets": disturbed_targets(recs),
        "failures": {c: failures.get(c, 0) for c in FAILURE_CLASSES},
        "collision_contacts": collision_contacts(recs),
        "collision_places": collision_places(recs),
        "failures_by_category": {
            c: dict(Counter(r["failure"] for r in recs if r["category"] == c and not r["success"]))
            for c in CATEGORY_ORDER
        },
        "failures_by_layer": {
            str(lay): dict(
                Counter(r["failure"] for r in recs if r["layer"] == lay and not r["success"])
            )
            for lay in LAYERS
        },
        "recoveries": {
            "regrasp": rec_kinds.get("regrasp", 0),
            "backoff": rec_kinds.get("backoff", 0),
            "relocate": rec_kinds.get("relocate", 0),
            "reobserve": rec_kinds.get("reobserve", 0),
            "trials_with_recovery": len(with_rec),
            "success_after_recovery": rate(r["success"] for r in with_rec).to_dict(),
        },
        "chosen_view": dict(Counter(str(r["chosen_view"]) for r in recs)),
        # The first plan against the truth (records before 2026-12-25 have no plan_score).
        "plan_scores": summarise_plan_scores(r.get("plan_score") for r in recs),
        # Steps whose arm command the agent's shelf guard changed (0 with the guard off).
        "guarded_steps": sum(int(r.get("guarded_steps", 0)) for r in recs),
        # Sub-tasks whose lift the agent held (``AgentConfig.hold_lift_m``; 0 with it off).
        "lift_holds": lift_holds(recs),
        "scripted_motions": scripted_motions(recs),
        "total_steps": sum(int(r["steps"]) for r in recs),
        "mean_steps": mean_or_nan(r["steps"] for r in recs),
        "mean_wall_time_s": mean_or_nan(r["wall_time_s"] for r in recs),
        "total_wall_time_s": wall,
        "trials_per_minute": 60.0 * len(recs) / wall if wall > 0 else None,
        "mean_policy_s": mean_or_nan(r["policy_s"] for r in recs),
        "mean_planner_s": mean_or_nan(r["planner_s"] for r in recs),
        "trial_ids": [r["trial_id"] for r in records],
        # Paired comparisons use these: an errored trial has no outcome.
        "outcomes": {r["trial_id"]: bool(r["success"]) for r in recs},
        "errors": [
            {
                "index": r["index"],
                "trial_id": r["trial_id"],
                "error": r.get("error"),
                "kind": r.get("error_kind", "exception"),
            }
            for r in errored
        ],
    }


def _fmt(d: dict) -> str:
    return Rate(d["successes"], d["trials"], d["ci95"][0], d["ci95"][1]).fmt()


def category_table(summaries: dict[str, dict]) -> list[str]:
    """Table II's layout, one SR column per method: 'SR % [95% CI]'."""
    methods = list(summaries)
    first = next(iter(summaries.values()))
    head = (
        "| Object Category | Trials | " + " | ".join(f"{m} SR % [95% CI]" for m in methods) + " |"
    )
    lines = [head, "|" + "---|" * (2 + len(methods))]
    for c in CATEGORY_ORDER:
        cells = [_fmt(s["per_category"][c]) for s in summaries.values()]
        lines.append(
            f"| {CATEGORY_LABELS[c]} | {first['per_category'][c]['trials']} | "
            + " | ".join(cells)
            + " |"
        )
    cells = [_fmt(s["overall"]) for s in summaries.values()]
    lines.append(
        f"| **Overall Average** | {first['overall']['trials']} | " + " | ".join(cells) + " |"
    )
    return lines


LAYER_LABELS = {"1": "1 (bottom)", "2": "2 (middle)", "3": "3 (top)"}


def layer_rates_table(summaries: dict[str, dict]) -> list[str]:
    """Success by shelf layer, one 'SR % [95% CI]' column per method (the paper's Sec. IV-D:
    success falls with the layer's height)."""
    first = next(iter(summaries.values()))
    lines = [
        "| Layer | Trials | " + " | ".join(f"{m} SR % [95% CI]" for m in summaries) + " |",
        "|" + "---|" * (2 + len(summaries)),
    ]
    for lay, name in LAYER_LABELS.items():
        cells = [_fmt(s["per_layer"][lay]) for s in summaries.values()]
        lines.append(
            f"| {name} | {first['per_layer'][lay]['trials']} | " + " | ".join(cells) + " |"
        )
    return lines


def layer_table(s: dict) -> list[str]:
    lines = [
        "| Layer | Trials | SR % [95% CI] | Shelf collisions | Most common failure |",
        "|---|---|---|---|---|",
    ]
    for lay, name in LAYER_LABELS.items():
        fails = s["failures_by_layer"][lay]
        common = max(fails.items(), key=lambda kv: kv[1]) if fails else None
        common_s = f"{FAILURE_CLASSES[common[0]][0]} ({common[1]})" if common else "--"
        lines.append(
            f"| {name} | {s['per_layer'][lay]['trials']} | {_fmt(s['per_layer'][lay])} | "
            f"{fails.get('shelf_collision', 0)} | {common_s} |"
        )
    return lines


def failure_table(s: dict) -> list[str]:
    n = s["overall"]["trials"]  # errored trials are no failure
    n_fail = sum(s["failures"].values())
    lines = [
        "| Failure class | Count | % of trials | % of failures | Definition |",
        "|---|---|---|---|---|",
    ]
    for c, (label, definition) in FAILURE_CLASSES.items():
        k = s["failures"].get(c, 0)
        pt = f"{100 * k / n:.1f}" if n else "--"
        pf = f"{100 * k / n_fail:.1f}" if n_fail else "--"
        lines.append(f"| {label} (`{c}`) | {k} | {pt} | {pf} | {definition} |")
    lines.append(
        f"| **all failures** | {n_fail} | {100 * n_fail / n:.1f} | 100 | |"
        if n
        else "| **all failures** | 0 | -- | -- | |"
    )
    return lines


def failure_by_category_table(s: dict) -> list[str]:
    used = [c for c in FAILURE_CLASSES if s["failures"].get(c, 0)]
    if not used:
        return ["No failures."]
    lines = ["| Category | " + " | ".join(FAILURE_CLASSES[c][0] for c in used) + " | failure rate % |",
             "|---|" + "---|" * (len(used) + 1)]  # fmt: skip
    for cat in CATEGORY_ORDER:
        f = s["failures_by_category"][cat]
        pc = s["per_category"][cat]
        fr = f"{100 * (1 - pc['rate']):.1f}" if pc["trials"] else "--"
        lines.append(
            f"| {CATEGORY_LABELS[cat]} | "
            + " | ".join(str(f.get(c, 0)) for c in used)
            + f" | {fr} |"
        )
    return lines


def _provenance_lines(starts: Sequence[dict]) -> list[str]:
    if not starts:
        return []
    last = starts[-1]
    code = f"commit `{last['commit'][:10]}`" if last.get("commit") else "no git checkout"
    if last.get("dirty"):
        code += " with uncommitted changes"
    # The family/model numbers and torch's kernels (recorded since 2026-12-22) tell apart two
    # machines of one marketing name, which can round differently.
    detail = ", ".join(
        str(v) for v in (last.get("cpu_id"), last.get("torch_cpu_capability")) if v is not None
    )
    cpu = f"{last.get('cpu')} [{detail}]" if detail else str(last.get("cpu"))
    line = (
        f"- ran on: {cpu} ({last.get('cpu_count')} cores), spacedex "
        f"{last.get('spacedex')} ({code}), MuJoCo {last.get('mujoco')}, torch {last.get('torch')}"
    )
    if len(starts) > 1:
        mixed = machine_differences({"this run": list(starts)})
        line += f"; {len(starts)} starts" + (f" -- {'; '.join(mixed)}" if mixed else "")
    return [line]


def oracle_line(oracles: Sequence[str] | None) -> str:
    """Which of the simulator's truth the agent used, for the header of every table."""
    if not oracles:
        return "Oracles: none (the agent ran on what a real robot senses)."
    from spacedex.agent.oracles import ORACLES

    named = "; ".join(f"**{o}** ({ORACLES[o]})" if o in ORACLES else o for o in oracles)
    return f"Oracles (the simulator's truth the agent used): {named}."


def render_report(
    s: dict, cfg: dict, plots: dict[str, str], tactile: dict, videos: list[str]
) -> str:
    L: list[str] = [
        f"# Evaluation: {s['method']} on {s['seed_set']}",
        "",
        describe_seed_set(s["seed_set"], s.get("n_planned")),
        "",
        oracle_line(s.get("oracles")),
        "",
    ]
    status = "complete" if s["complete"] else f"PARTIAL: {s['n_trials']} of {s['n_planned']} trials"
    if s.get("n_errors"):
        status += f"; {s['n_errors']} ERRORED, in no rate"
    L += [
        f"- trials: {s['n_trials']} ({status}); policy `{cfg['policy']}`, planner `{cfg['planner']}`, "
        f"image {cfg['image_size']} px, max {cfg['max_steps']} steps per trial "
        f"(+{upgrade_identity(cfg)['steps_per_blocker']} per blocker)",
        f"- overall success: **{_fmt(s['overall'])}** (% [95% Wilson interval])",
        f"- planner faults injected: {planner_faults(cfg)}",
        *_provenance_lines(s.get("provenance") or []),
        *_error_lines(s),
        "",
        "## Success by object category (Table II layout)",
        "",
        *category_table({s["method"]: s}),
        "",
        "## Success by shelf layer (Sec. IV-D)",
        "",
        *layer_table(s),
        "",
        "## Failure breakdown",
        "",
        *failure_table(s),
        "",
        "Failures by category:",
        "",
        *failure_by_category_table(s),
        *collision_place_table({"run": s.get("collision_places") or {}}),
        *(
            [
                "",
                "What touched in the shelf collisions (robot part / shelf part: trials): "
                + "; ".join(f"{k}: {v}" for k, v in s["collision_contacts"].items()),
            ]
            if s.get("collision_contacts")
            else []
        ),
        "",
        "## Occlusion and shelf variants",
        "",
        "| Scenes | Trials | SR % [95% CI] |",
        "|---|---|---|",
        f"| target occluded at the start | {s['occlusion']['occluded']['trials']} | {_fmt(s['occlusion']['occluded'])} |",
        f"| unoccluded | {s['occlusion']['unoccluded']['trials']} | {_fmt(s['occlusion']['unoccluded'])} |",
    ]
    for v, r in s["per_shelf_variant"].items():
        L.append(f"| shelf `{v}` | {r['trials']} | {_fmt(r)} |")
    if s.get("shelf_by_occlusion"):  # summaries written before 2026-12-20 lack it
        L += ["", "| Shelf | unoccluded: successes / trials | occluded |", "|---|---|---|"]
        for v, r in s["shelf_by_occlusion"].items():
            free, occ = r["unoccluded"], r["occluded"]
            L.append(
                f"| `{v}` | {free['successes']} / {free['trials']} | {occ['successes']} / {occ['trials']} |"
            )
    if "occluded_ended_in" in s:  # summaries written before 2026-12-17 lack it
        ended = ", ".join(f"{k}: {v}" for k, v in s["occluded_ended_in"].items())
        L += ["", f"Occluded trials by the sub-task they ended in: {ended}."]
    d = s.get("disturbed_targets") or {}
    if d.get("grasp_began"):
        undisturbed = d["grasp_began"] - d["disturbed"]
        L.append(
            f"Of the {d['grasp_began']} occluded trials whose target's grasp began, the removals had "
            f"moved the target more than {DISTURBED_MOVE_M * 100:.0f} cm or tipped it more than "
            f"{DISTURBED_TIP_DEG:.0f}° in {d['disturbed']} ({d['disturbed_succeeded']} grasped); "
            f"{d['undisturbed_succeeded']} of the other {undisturbed} were grasped."
            + (
                f" Of the disturbed, {d['disturbed_by_grasp']} already were when the first "
                f"place-aside began (the blocker's grasp), {d['disturbed_after_grasp']} only "
                "after it (the carry out and the way home)."
                if d.get("disturbed_by_grasp", 0) + d.get("disturbed_after_grasp", 0)
                else ""
            )
            + (
                f" {d['toppled']} of the disturbed lay toppled (tipped past "
                f"{DISTURBED_TIP_DEG:.0f}°, fruit aside; {d['toppled_succeeded']} grasped)."
                if d.get("toppled")
                else ""
            )
        )
    rec = s["recoveries"]
    plan_lines = plan_score_lines(s.get("plan_scores"), planner_faults(cfg))
    L += ["", *plan_lines] if plan_lines else []
    L += [
        "",
        "## Local recovery",
        "",
        f"- re-grasps after a detected slip: {rec['regrasp']}; back-offs after shelf contact: {rec['backoff']}; "
        f"target re-located after its mask was lost: {rec.get('relocate', 0)}; "
        f"target re-observed after a removal: {rec.get('reobserve', 0)}",
        f"- trials with at least one recovery: {rec['trials_with_recovery']}, of which successful: "
        f"{_fmt(rec['success_after_recovery'])}",
        f"- chosen views: {', '.join(f'{k}: {v}' for k, v in sorted(s['chosen_view'].items()))}",
        *_guard_lines(s, cfg.get("agent", {})),
        *_hold_lines(s, cfg.get("agent", {})),
        "",
        "## Effort",
        "",
        f"- mean steps per trial: {s['mean_steps']:.1f}; mean wall time per trial: {s['mean_wall_time_s']:.2f} s "
        f"(planner {s['mean_planner_s']:.3f} s, policy {s['mean_policy_s']:.2f} s)",
        f"- throughput: {s['trials_per_minute']:.2f} trials/min (sum of per-trial wall times)"
        if s["trials_per_minute"]
        else "- throughput: --",
        *_scripted_lines(s),
        "",
        "## Figures",
        "",
    ]
    for title, rel in plots.items():
        L.append(f"- {title}: `{rel}`")
    for cat, t in tactile.items():
        if t:
            onsets = ", ".join(
                f"{k} {v:.2f}s" if v is not None else f"{k} --"
                for k, v in t["first_contact_s"].items()
            )
            L.append(
                f"- tactile profile, {cat}: trial {t['index']} ({t['object']}); first contact: {onsets}"
            )
        else:
            L.append(f"- tactile profile, {cat}: no trial with fingertip contact")
    if videos:
        L += ["", "## Videos", ""] + [f"- `{v}`" for v in videos]
    L.append("")
    return "\n".join(L)


def _error_lines(s: dict) -> list[str]:
    errors = s.get("errors") or []
    if not errors:
        return []
    down = sum(e.get("kind") == "backend_unavailable" for e in errors)
    why = f", {down} of them with the planner's back-end unavailable" if down else ""
    return [
        f"- **WARNING: {len(errors)} of {s['n_trials']} trials ERRORED{why}.** They are neither "
        f"successes nor failures: every rate here is over the other {s['overall']['trials']} "
        "trials (tracebacks in `errors.log`; a rerun retries them): "
        + "; ".join(f"trial {e['index']}: {e['error']}" for e in errors[:5])
    ]


def collision_place_table(runs: Mapping[str, Mapping[str, Mapping[str, int]]]) -> list[str]:
    """Markdown lines for ``collision_places`` tallies ({run name: places}), places no run struck
    left out, nothing when none struck. One run gets a column per robot part and a total; several
    get one "fingers / palm / arm" cell per run."""
    places = [p for p in SHELF_PLACES if any(sum(r.get(p, {}).values()) for r in runs.values())]
    if not places:
        return []

    def counts(r: Mapping[str, Mapping[str, int]], place: str) -> list[int]:
        return [r.get(place, {}).get(part, 0) for part in ROBOT_PARTS]

    def total(r: Mapping[str, Mapping[str, int]]) -> int:
        return sum(sum(counts(r, p)) for p in SHELF_PLACES)

    if len(runs) == 1:
        (r,) = runs.values()
        what, head = "trials", [*ROBOT_PARTS, "all"]
        rows = [[str(c) for c in [*counts(r, p), sum(counts(r, p))]] for p in places]
        by_part = [sum(c) for c in zip(*(counts(r, p) for p in SHELF_PLACES), strict=True)]
        totals = [str(c) for c in [*by_part, total(r)]]
    else:
        what, head = " / ".join(ROBOT_PARTS), list(runs)
        rows = [[" / ".join(map(str, counts(r, p))) for r in runs.values()] for p in places]
        totals = [str(total(r)) for r in runs.values()]
    lines = [
        "",
        f"Shelf collisions by where they struck, relative to the target's layer ({what}):",
        "",
        "| Struck | " + " | ".join(head) + " |",
        "|---|" + "---|" * len(head),
    ]
    lines += [f"| {p} | " + " | ".join(cells) + " |" for p, cells in zip(places, rows, strict=True)]
    return [*lines, "| all | " + " | ".join(totals) + " |"]


def _guard_lines(s: dict, agent: dict) -> list[str]:
    if not agent.get("shelf_guard"):
        return []
    total = s.get("total_steps") or 0
    share = f"{100.0 * s.get('guarded_steps', 0) / total:.1f} %" if total else "--"
    return [
        f"- shelf guard on (clearance {agent.get('shelf_guard_clearance')} m, at most "
        f"{agent.get('shelf_guard_max_step')} rad per step, brake {agent.get('shelf_guard_brake')}):"
        f" it changed the arm command on {s.get('guarded_steps', 0)} of {total} steps ({share})"
    ]


def _scripted_lines(s: dict) -> list[str]:
    m = s.get("scripted_motions")
    if not m:
        return []
    parts = [
        f"{m[k]['n']} {name}, mean {m[k]['mean_steps']:.0f} control steps"
        for k, name in (("place_aside", "place-asides"), ("retreat", "retreats"))
        if m[k]["n"]
    ]
    return [f"- scripted motions in the removals: {'; '.join(parts) or 'none'}"]


def _hold_lines(s: dict, agent: dict) -> list[str]:
    if not agent.get("hold_lift_m") or "lift_holds" not in s:
        return []
    h = s["lift_holds"]
    return [
        f"- lift held once the hand had risen {agent['hold_lift_m']} m while touching: "
        f"{h['targets']} targets ({h['targets_grasped']} then grasped), {h['removals']} removals"
    ]


def write_report(
    out: str | Path,
    records: Sequence[dict],
    cfg: Any,
    seed_set: str,
    method: str,
    planned: Sequence[str],
) -> dict[str, Any]:
    """Write results.json, report.md and plots/ in ``out`` for ``method``'s ``records`` of the
    ``planned`` trial ids; returns the summary."""
    out = Path(out)
    summary = build_summary(records, method, seed_set, planned)
    plots_dir = out / "plots"
    plots = {
        "success by category": plot_success_by_category(
            {summary["method"]: summary}, plots_dir / "success_by_category.png"
        ),
        "success by layer": plot_success_by_layer(
            {summary["method"]: summary}, plots_dir / "success_by_layer.png"
        ),
        "failure breakdown": plot_failure_breakdown(
            {summary["method"]: summary}, plots_dir / "failure_breakdown.png"
        ),
    }
    tactile_path, tactile = plot_tactile_profiles(records, plots_dir / "tactile_profiles.png")
    plots["fingertip force-intensity profiles"] = tactile_path
    rel = {k: str(Path(v).relative_to(out)) for k, v in plots.items()}
    videos = [r["video"] for r in records if r.get("video")]
    summary["plots"] = rel
    summary["tactile_figure"] = tactile
    summary["videos"] = videos
    summary["config"] = cfg.to_dict()
    summary["provenance"] = read_provenance(out)
    atomic_write_json(out / "results.json", summary)
    atomic_write_text(
        out / "report.md", render_report(summary, cfg.to_dict(), rel, tactile, videos)
    )
    return summary
