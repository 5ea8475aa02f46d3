"""Compare evaluation directories on their paired trials; the ablation runner (Table IV).

    spacedex compare DIR_A DIR_B [DIR_C ...] [--out DIR]
    spacedex compare A_s0,A_s1 B_s0,B_s1 [--out DIR]     # pooled over sampling seeds (pooled.py)

The first directory is the reference. Every directory must hold the same trials (same trial
ids, i.e. the same seed set and split), all finished; otherwise ``compare`` refuses with the
differing trials named. For each other method: the success-rate difference to the reference,
McNemar's exact test on the discordant pairs (two-sided; significant at p < 0.05) and a 95%
paired bootstrap interval of the difference. A trial whose outcome is ``error`` in any run (it
raised, or the planner's back-end was down) is left out of the pairs, with a warning.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from spacedex.errors import InputError
from spacedex.evaluation.metrics import coverage_line, paired_test, trial_coverage
from spacedex.evaluation.pairing import (  # also importable from here, as before
    check_paired,
    errored_warning,
    load_run,
    paired_cells,
    paired_ids,
    set_line,
    write_outputs,
)
from spacedex.evaluation.report import (
    category_table,
    collision_place_table,
    layer_rates_table,
    oracle_line,
)
from spacedex.io import atomic_write_json, atomic_write_text
from spacedex.provenance import machine_differences


def compare_runs(runs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    ids, excluded = paired_ids(runs, check_paired(runs))
    names = list(runs)
    ref = names[0]
    a = [runs[ref]["outcomes"][t] for t in ids]
    tests = {}
    for n in names[1:]:
        b = [runs[n]["outcomes"][t] for t in ids]
        tests[n] = paired_test(a, b).to_dict()
    return {
        "reference": ref,
        "methods": names,
        "n_trials": len(ids),
        "excluded_trials": excluded,
        "seed_set": runs[ref]["seed_set"],
        "overall": {n: runs[n]["overall"] for n in names},
        "oracles": {n: runs[n].get("oracles") or ["(all: pre-boundary)"] for n in names},
        "tests_vs_reference": tests,
        "coverage": trial_coverage([[bool(runs[n]["outcomes"][t]) for t in ids] for n in names]),
        "machine_differences": machine_differences(
            {n: runs[n].get("provenance") or [] for n in names}
        ),
    }


def render_comparison(runs: Mapping[str, Mapping[str, Any]], result: Mapping[str, Any]) -> str:
    ref = result["reference"]
    L = [
        f"# Comparison on {result['seed_set']} ({result['n_trials']} paired trials)",
        "",
        set_line(result),
        *errored_warning(result.get("excluded_trials") or []),
        "",
        *(f"- {n}: {oracle_line(o)}" for n, o in (result.get("oracles") or {}).items()),
        "",
        "Success rate % [95% Wilson interval] per category (Table II layout):",
        "",
        *category_table(dict(runs)),
        "",
        "By shelf layer:",
        "",
        *layer_rates_table(dict(runs)),
        "",
        f"Paired tests against `{ref}` (McNemar exact on discordant trials; bootstrap 95% CI of the difference):",
        "",
        "| Method | SR % | Δ vs ref (pp) | 95% CI (pp) | ref-only / method-only | p (McNemar) | significant |",
        "|---|---|---|---|---|---|---|",
        f"| {ref} (ref) | {100 * runs[ref]['overall']['rate']:.1f} | -- | -- | -- | -- | -- |",
    ]
    for n, t in result["tests_vs_reference"].items():
        L.append(
            f"| {n} | {100 * runs[n]['overall']['rate']:.1f} | {paired_cells(t)} | "
            f"{'yes' if t['significant'] else 'no'} |"
        )
    L += ["", coverage_line(result["coverage"])]
    mixed = result["machine_differences"]
    if mixed:
        L += [
            "",
            "**Not run on the same machine**, so a trial can differ for that reason alone "
            "(MuJoCo and torch round differently across CPUs and versions): "
            + "; ".join(mixed)
            + ".",
        ]
    if all(s.get("collision_places") for s in runs.values()):
        L += collision_place_table({n: s["collision_places"] for n, s in runs.items()})
    L.append("")
    return "\n".join(L)


def write_comparison(
    dirs: Sequence[str | Path], out: str | Path | None, names: Sequence[str] | None = None
) -> tuple[dict[str, Any], str]:
    if len(dirs) < 2:
        raise InputError(f"compare needs at least two evaluation directories, got {len(dirs)}")
    loaded = [load_run(d) for d in dirs]
    labels = list(names) if names else [s["method"] for s in loaded]
    if len(set(labels)) != len(labels):  # two checkpoints with the same name: use the dirs
        labels = [str(d) for d in dirs]
    runs = dict(zip(labels, loaded, strict=True))
    result = compare_runs(runs)
    text = render_comparison(runs, result)
    if out is not None:
        result["dirs"] = [str(d) for d in dirs]
        write_outputs(out, result, text, runs)
    return result, text


def compare_main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(
        prog="spacedex compare", description="one table from several evaluation directories"
    )
    p.add_argument("dirs", nargs="+", help="evaluation directories; the first is the reference. "
                   "A method at several sampling seeds (pooled over them): a directory of "
                   "'spacedex eval --policy-seeds', or its directories comma-separated, e.g. "
                   "A_s0,A_s1 B_s0,B_s1")  # fmt: skip
    p.add_argument("--out", default=None, help="write compare.md, compare.json and plots here")
    p.add_argument("--training-runs", action="store_true",
                   help="a method's comma-separated directories are its separate training runs "
                   "(different checkpoints), pooled; the k-th of each at one sampling seed")  # fmt: skip
    args = p.parse_args(list(argv))
    from spacedex.evaluation.pooled import method_dirs, write_pooled_comparison

    groups = [method_dirs(d) for d in args.dirs]
    if args.training_runs and not any(len(g) > 1 for g in groups):
        raise InputError("--training-runs needs a method with several directories, e.g. A_t0,A_t1")
    if any(len(g) > 1 for g in groups):
        _, text = write_pooled_comparison(groups, args.out, args.training_runs)
    else:
        _, text = write_comparison([g[0] for g in groups], args.out)
    print(text)
    return 0


main = compare_main  # so the top-level CLI can dispatch "compare" to this module's main


# -- ablations (Table IV) ---------------------------------------------------------------------


def safe_name(name: str) -> str:
    """Table names like "w/o Arm-Hand Separation" as directory names ("w_o_Arm-Hand_Separation")."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def run_ablation(
    variants: Mapping[str, str],
    base: Any,
    out: str | Path,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate each ``{name: policy spec}`` on ``base``'s trial set into ``out/<name>``, then
    write ``out/ablation.md`` / ``ablation.json``: Table IV (SR, drop vs the first = full model,
    with paired significance). Resumable: finished trials of each variant are skipped."""
    from spacedex.evaluation.runner import evaluate

    if len(variants) < 2:
        raise InputError(
            f"an ablation needs the full model and at least one variant, got {list(variants)}"
        )
    out = Path(out)
    runs: dict[str, dict] = {}
    for name, spec in variants.items():
        cfg = base.override(policy=spec, method=name)
        runs[name] = evaluate(cfg, out / safe_name(name), progress=progress)
    result = compare_runs(runs)
    full = next(iter(runs))
    L = [
        f"# Ablations on {result['seed_set']} ({result['n_trials']} paired trials)",
        "",
        set_line(result),
        *errored_warning(result["excluded_trials"]),
        "",
        "| Model Variant | SR % [95% CI] | Relative Drop (pp) | p (McNemar vs full) |",
        "|---|---|---|---|",
    ]
    from spacedex.evaluation.report import _fmt

    L.append(f"| **{full} (Full)** | {_fmt(runs[full]['overall'])} | --- | --- |")
    for n, t in result["tests_vs_reference"].items():
        L.append(
            f"| {n} | {_fmt(runs[n]['overall'])} | {0.0 - 100 * t['difference']:.1f} | {t['p_value']:.4f} |"
        )
    text = "\n".join(L) + "\n"
    atomic_write_json(out / "ablation.json", {**result, "variants": dict(variants)})
    atomic_write_text(out / "ablation.md", text)
    return {**result, "table": text}
