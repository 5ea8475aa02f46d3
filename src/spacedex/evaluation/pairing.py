"""Finished evaluations loaded and paired on their common trials: what ``compare`` (one run per
method) and ``pooled`` (several seeds per method) share.

A trial whose outcome is ``error`` in any run (it raised, or the planner's back-end was down) is
left out of the pairs, with a warning.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from spacedex.errors import InputError
from spacedex.evaluation.plots import (
    plot_failure_breakdown,
    plot_success_by_category,
    plot_success_by_layer,
)
from spacedex.evaluation.report import collision_places
from spacedex.evaluation.seeds import describe_seed_set
from spacedex.io import atomic_write_json, atomic_write_text, read_jsonl
from spacedex.outputs import claim_directory
from spacedex.provenance import read_provenance


def load_run(directory: str | Path) -> dict[str, Any]:
    """results.json of an evaluation directory, with the per-trial outcomes."""
    path = Path(directory) / "results.json"
    if not path.is_file():
        raise InputError(f"{directory} is not an evaluation directory: {path} does not exist")
    s = json.loads(path.read_text())
    if "outcomes" not in s:
        raise InputError(f"{path} has no per-trial outcomes; re-run spacedex eval on it")
    trials = Path(directory) / "trials.jsonl"
    if "collision_places" not in s and trials.is_file():  # written before the field existed
        s["collision_places"] = collision_places(read_jsonl(trials))
    if "provenance" not in s:
        s["provenance"] = read_provenance(directory)
    return s


def check_paired(runs: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The common trial ids, or an error naming which run differs and how."""
    names = list(runs)
    ref_name = names[0]
    ref = runs[ref_name]
    for n, s in runs.items():
        if not s.get("complete", False):
            raise InputError(
                f"{n} is incomplete ({s['n_trials']} of {s['n_planned']} trials); finish it "
                "(rerun the same spacedex eval command) before comparing"
            )
    ref_ids = list(ref["trial_ids"])
    for n in names[1:]:
        ids = list(runs[n]["trial_ids"])
        if set(ids) != set(ref_ids):
            only_ref = sorted(set(ref_ids) - set(ids))[:3]
            only_n = sorted(set(ids) - set(ref_ids))[:3]
            raise InputError(
                f"cannot compare {ref_name} ({ref['seed_set']}, {len(ref_ids)} trials) with {n} "
                f"({runs[n]['seed_set']}, {len(ids)} trials): their trial seeds differ "
                f"(e.g. only in {ref_name}: {only_ref}; only in {n}: {only_n}). Evaluate both "
                "on the same --seed-set/--seeds"
            )
    return ref_ids


def scored(run: Mapping[str, Any]) -> set[str]:
    """The trial ids with an outcome: an ``error`` trial has none (results.json written before
    2026-12-24 listed it in ``outcomes`` as a failure; its ``errors`` entry says otherwise)."""
    errored = {e["trial_id"] for e in run.get("errors") or []}
    return {t for t in run["outcomes"] if t not in errored}


def paired_ids(
    runs: Mapping[str, Mapping[str, Any]], ids: Sequence[str]
) -> tuple[list[str], list[str]]:
    """(``ids`` with an outcome in every run, those left out because some run errored)."""
    keep = set.intersection(*(scored(s) for s in runs.values()))
    paired = [t for t in ids if t in keep]
    if not paired:
        raise InputError(f"no trial has an outcome in every one of {list(runs)}: all errored")
    return paired, [t for t in ids if t not in keep]


def errored_warning(excluded: Sequence[str]) -> list[str]:
    if not excluded:
        return []
    return [
        "",
        f"**WARNING: {len(excluded)} trials ERRORED in at least one run** (they raised, or the "
        "planner's back-end was down) and are left out of the paired tests; each run's own "
        f"rates are over its trials that did not error. Left out: {', '.join(excluded[:10])}"
        + (" ..." if len(excluded) > 10 else ""),
    ]


def paired_cells(t: Mapping[str, Any]) -> str:
    """A paired test as table cells: difference | bootstrap CI | discordant | McNemar p."""
    lo, hi = t["ci95"]
    return (
        f"{100 * t['difference']:+.1f} | [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
        f"{t['a_only']} / {t['b_only']} | {t['p_value']:.4f}"
    )


def set_line(result: Mapping[str, Any]) -> str:
    """The compared trial set and its role, in one sentence (the tables' second line)."""
    n = result["n_trials"] + len(result.get("excluded_trials") or [])
    return describe_seed_set(result["seed_set"], n)


def write_outputs(
    out: str | Path, result: Mapping[str, Any], text: str, summaries: Mapping[str, Any]
) -> None:
    """compare.json, compare.md and the grouped plots of ``summaries`` (one per method) in OUT."""
    out = claim_directory(out, "compare", legacy=("compare.json",))
    atomic_write_json(out / "compare.json", result)
    atomic_write_text(out / "compare.md", text)
    plot_success_by_category(summaries, out / "success_by_category.png")
    plot_success_by_layer(summaries, out / "success_by_layer.png")
    plot_failure_breakdown(summaries, out / "failure_breakdown.png")
