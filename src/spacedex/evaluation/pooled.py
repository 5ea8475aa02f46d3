"""Evaluate and compare methods over several sampling seeds of the policy.

    spacedex eval --policy CKPT ... --policy-seeds 0:2 --out A     # A/seed_0, A/seed_1, A/seeds.json
    spacedex compare A B [--out DIR]
    spacedex compare A_s0,A_s1 B_s0,B_s1 [--out DIR]
    spacedex compare --training-runs A_t0,A_t1 B_t0,B_t1 [--out DIR]

Each argument of ``compare`` is one method: a directory written by ``eval --policy-seeds``, or
its evaluation directories at its sampling seeds (``--agent-set policy_seed=K``),
comma-separated. The k-th directory of every method must be
at the same seed and hold the same finished trials; a method's directories must evaluate one
policy. The first method is the reference. Per seed, the paired tests of ``spacedex compare``;
pooled, the successes over all seeds, McNemar's exact test on all pairs together (as if
independent) and a bootstrap interval that resamples the scenes with all their seeds
together, since a scene at two seeds is not two independent trials.

With ``--training-runs`` a method's directories are its separate training runs (checkpoints
trained at different training seeds, say), pooled the same way: one training run moves a
model by several points on these trial sets, more than its sampling seed does. The k-th run of
every method must then be at the same sampling seed.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from spacedex.errors import InputError
from spacedex.evaluation.metrics import (
    Rate,
    coverage_line,
    paired_test,
    pooled_paired_test,
    trial_coverage,
    wilson_interval,
)
from spacedex.evaluation.pairing import (
    check_paired,
    errored_warning,
    load_run,
    paired_cells,
    paired_ids,
    set_line,
    write_outputs,
)
from spacedex.evaluation.report import category_table, layer_rates_table
from spacedex.evaluation.runner import same_policy
from spacedex.io import atomic_write_json

SEED_SUFFIX = re.compile(r"[-_]s\d+$")  # "SpaceDex-paint240-s0": this project's seed suffix
SEEDS_FILE = "seeds.json"


def seed_dir(out: str | Path, policy_seed: int) -> Path:
    """Where ``eval --policy-seeds`` puts the run at one sampling seed."""
    return Path(out) / f"seed_{policy_seed}"


def evaluate_seeds(
    cfg: Any,
    out: str | Path,
    policy_seeds: Sequence[int],
    progress: bool = True,
    **options: Any,
) -> dict[str, Any]:
    """``evaluate`` at each sampling seed (``cfg.agent.policy_seed`` = K) into OUT/seed_K/, the
    method named NAME-sK; OUT/seeds.json lists the runs and the pooled rate. Each seed's run
    resumes as ``spacedex eval`` does; ``options`` (device, rerun) go to each ``evaluate``."""
    from spacedex.evaluation.runner import evaluate, method_name
    from spacedex.outputs import claim_directory

    if not policy_seeds:
        raise InputError("--policy-seeds is empty; expected at least one seed")
    out, name = Path(out), method_name(cfg)
    claim_directory(out, "eval", legacy=(SEEDS_FILE,))
    runs = []
    for k in policy_seeds:
        seed_cfg = cfg.override(**{"agent.policy_seed": k, "method": f"{name}-s{k}"})
        runs.append(evaluate(seed_cfg, seed_dir(out, k), progress=progress, **options))
    sweep = {
        "method": name,
        "seed_set": runs[0]["seed_set"],
        "trials_per_seed": runs[0]["n_trials"],
        "policy_seeds": list(policy_seeds),
        "dirs": [str(seed_dir(out, k)) for k in policy_seeds],
        "successes": {
            str(k): r["overall"]["successes"] for k, r in zip(policy_seeds, runs, strict=True)
        },
        "pooled": pool_summary(runs)["overall"],
        # Trials in no rate: they raised, or the planner's back-end was down.
        "errors": {str(k): r.get("n_errors", 0) for k, r in zip(policy_seeds, runs, strict=True)},
    }
    atomic_write_json(out / SEEDS_FILE, sweep)
    return sweep


def method_dirs(arg: str) -> list[str]:
    """One ``compare`` argument as a method's evaluation directories: DIR_s0,DIR_s1, or a
    directory ``eval --policy-seeds`` wrote (its seeds.json), or one evaluation directory."""
    if "," in arg:
        return [part for part in arg.split(",") if part]
    listing = Path(arg) / SEEDS_FILE
    if listing.is_file() and not (Path(arg) / "results.json").is_file():
        seeds = json.loads(listing.read_text())["policy_seeds"]
        return [str(seed_dir(arg, k)) for k in seeds]
    return [arg]


def _policy_seed(run: Mapping[str, Any], where: str) -> int:
    try:
        return int(run["config"]["agent"]["policy_seed"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: results.json records no agent policy_seed") from None


def check_seed_groups(
    groups: Mapping[str, Sequence[Mapping[str, Any]]],
    dirs: Mapping[str, Sequence[str]],
    training_runs: bool = False,
) -> list[int]:
    """The sampling seeds, in order; an error naming the directory when a method's runs are of
    two policies or repeat a seed (with ``training_runs``: repeat a policy at one seed), or
    when methods were not run at the same seeds."""
    seeds: list[int] | None = None
    for name, runs in groups.items():
        these = [_policy_seed(r, d) for r, d in zip(runs, dirs[name], strict=True)]
        policies = [str(r["config"].get("policy")) for r in runs]
        if training_runs:
            seen: list[tuple[str, int]] = []
            for policy, seed in zip(policies, these, strict=True):
                if any(seed == s and same_policy(policy, p) for p, s in seen):
                    raise InputError(
                        f"{name}: its directories {list(dirs[name])} evaluate {policy} at "
                        f"policy_seed {seed} twice; --training-runs pools different checkpoints"
                    )
                seen.append((policy, seed))
        elif not all(same_policy(policies[0], p) for p in policies[1:]):
            raise InputError(
                f"{name}: its directories {list(dirs[name])} evaluate different policies "
                f"{policies}; one method is one policy at several seeds (separate training "
                "runs: --training-runs)"
            )
        elif len(set(these)) != len(these):
            raise InputError(
                f"{name}: its directories {list(dirs[name])} repeat a policy_seed {these}"
            )
        if seeds is None:
            seeds = these
        elif these != seeds:
            raise InputError(
                f"{name} was run at policy_seed {these}, the reference at {seeds}; give each "
                "method's directories in the same seed order"
            )
    assert seeds is not None
    return seeds


def pool_summary(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One summary of several runs on the same trials: successes and trials summed overall, per
    category and per layer (Wilson intervals again), failures summed, for the report's tables
    and plots."""

    def pooled(rates: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        k, n = sum(r["successes"] for r in rates), sum(r["trials"] for r in rates)
        return Rate(k, n, *wilson_interval(k, n)).to_dict()

    first = runs[0]
    failures: dict[str, int] = {}
    for r in runs:
        for cls, count in r["failures"].items():
            failures[cls] = failures.get(cls, 0) + count
    return {
        "method": first["method"],
        "overall": pooled([r["overall"] for r in runs]),
        "per_category": {
            c: pooled([r["per_category"][c] for r in runs]) for c in first["per_category"]
        },
        "per_layer": {
            lay: pooled([r["per_layer"][lay] for r in runs]) for lay in first["per_layer"]
        },
        "failures": failures,
        "n_errors": sum(r.get("n_errors", 0) for r in runs),
    }


def label(runs: Sequence[Mapping[str, Any]]) -> str:
    """The method's name without its seed suffix when only that differs between its runs."""
    names = {SEED_SUFFIX.sub("", r["method"]) for r in runs}
    return names.pop() if len(names) == 1 else runs[0]["method"]


def pooled_comparison(
    groups: Mapping[str, Sequence[Mapping[str, Any]]],
    seeds: Sequence[int],
    training_runs: bool = False,
) -> dict[str, Any]:
    names = list(groups)
    ref = names[0]
    # Every run on the same finished trials, whichever method and seed; an errored trial in
    # any run is left out of every pair.
    every = {f"{n} (seed {s})": groups[n][k] for n in names for k, s in enumerate(seeds)}
    ids, excluded = paired_ids(every, check_paired(every))
    per_seed = []
    for k, seed in enumerate(seeds):
        runs = {n: groups[n][k] for n in names}
        a = [runs[ref]["outcomes"][t] for t in ids]
        per_seed.append(
            {
                "seed": seed,
                "overall": {n: runs[n]["overall"] for n in names},
                "tests_vs_reference": {
                    n: paired_test(a, [runs[n]["outcomes"][t] for t in ids]).to_dict()
                    for n in names[1:]
                },
            }
        )

    def outcomes(n: str) -> list[list[bool]]:
        return [[bool(run["outcomes"][t]) for t in ids] for run in groups[n]]

    return {
        "reference": ref,
        "methods": names,
        "pooled_over": "training runs" if training_runs else "sampling seeds",
        "seeds": list(seeds),
        "n_trials": len(ids),
        "excluded_trials": excluded,
        "seed_set": groups[ref][0]["seed_set"],
        "per_seed": per_seed,
        "pooled": {n: pool_summary(groups[n])["overall"] for n in names},
        "pooled_tests_vs_reference": {
            n: pooled_paired_test(outcomes(ref), outcomes(n)).to_dict() for n in names[1:]
        },
        "coverage": trial_coverage([row for n in names for row in outcomes(n)]),
    }


def render_pooled(pooled: Mapping[str, Mapping[str, Any]], result: Mapping[str, Any]) -> str:
    ref, seeds, n = result["reference"], result["seeds"], result["n_trials"]
    if result.get("pooled_over") == "training runs":
        runs = [f"run {k + 1} (seed {s})" for k, s in enumerate(seeds)]
        over, one, many = f"{len(seeds)} training runs", "run", "runs"
    else:
        runs = [f"seed {s}" for s in seeds]
        over, one, many = f"sampling seeds {', '.join(map(str, seeds))}", "seed", "seeds"
    seed_cols = " | ".join(runs)
    L = [
        f"# Comparison on {result['seed_set']} over {over} ({n} paired trials at each)",
        "",
        set_line(result),
        *errored_warning(result.get("excluded_trials") or []),
        "",
        "Pooled success rate % [95% Wilson interval] per category (Table II layout):",
        "",
        *category_table(dict(pooled)),
        "",
        "By shelf layer, pooled:",
        "",
        *layer_rates_table(dict(pooled)),
        "",
        f"Against `{ref}`: successes at each {one}, then pooled (McNemar exact on all "
        f"{len(seeds) * n} pairs; bootstrap 95% CI resampling the {n} scenes with their {many} "
        "together):",
        "",
        f"| Method | {seed_cols} | pooled SR % | Δ vs ref (pp) | 95% CI (pp) | ref-only / method-only | p (McNemar) |",
        "|---|" + "---|" * (len(seeds) + 5),
    ]
    for name in result["methods"]:
        counts = " | ".join(str(s["overall"][name]["successes"]) for s in result["per_seed"])
        sr = f"{100 * pooled[name]['overall']['rate']:.1f}"
        t = result["pooled_tests_vs_reference"].get(name)
        if t is None:
            L.append(f"| {name} (ref) | {counts} | {sr} | -- | -- | -- | -- |")
            continue
        L.append(f"| {name} | {counts} | {sr} | {paired_cells(t)} |")
    L += [
        "",
        "At each (paired bootstrap 95% CI of the difference, McNemar exact):",
        "",
        "| Method | Run | Δ vs ref (pp) | 95% CI (pp) | ref-only / method-only | p (McNemar) |",
        "|---|---|---|---|---|---|",
    ]
    for run, s in zip(runs, result["per_seed"], strict=True):
        for name, t in s["tests_vs_reference"].items():
            L.append(f"| {name} | {run} | {paired_cells(t)} |")
    L += ["", coverage_line(result["coverage"]), ""]
    return "\n".join(L)


def write_pooled_comparison(
    groups: Sequence[Sequence[str | Path]], out: str | Path | None, training_runs: bool = False
) -> tuple[dict[str, Any], str]:
    """``groups[m]``: method m's evaluation directories, one per sampling seed (or, with
    ``training_runs``, one per training run)."""
    if len(groups) < 2:
        raise InputError(f"compare needs at least two methods, got {len(groups)}")
    sizes = {len(g) for g in groups}
    if len(sizes) != 1 or min(sizes) < 1:
        raise InputError(
            f"each method needs one directory per sampling seed, the same number for all: got "
            f"{[len(g) for g in groups]} ({[','.join(map(str, g)) for g in groups]})"
        )
    loaded = [[load_run(d) for d in g] for g in groups]
    labels = [label(runs) for runs in loaded]
    if len(set(labels)) != len(labels):  # two methods with the same name: use the dirs
        labels = [",".join(map(str, g)) for g in groups]
    by_name = dict(zip(labels, loaded, strict=True))
    dirs = {n: [str(d) for d in g] for n, g in zip(labels, groups, strict=True)}
    seeds = check_seed_groups(by_name, dirs, training_runs)
    result = pooled_comparison(by_name, seeds, training_runs)
    pooled = {n: pool_summary(runs) for n, runs in by_name.items()}
    text = render_pooled(pooled, result)
    if out is not None:
        result["dirs"] = dirs
        write_outputs(out, result, text, pooled)
    return result, text
