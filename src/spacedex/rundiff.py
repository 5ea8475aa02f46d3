"""``spacedex diff-runs A B``: where two runs differ, stage by stage.

    spacedex diff-runs DIR_A DIR_B [--stages data,train,eval] [--json FILE] [--no-progress]

A and B are two ``spacedex reproduce`` directories, or two of one kind of its parts: datasets
(``dataset.zarr`` inside), checkpoints (``model.safetensors`` or ``latest/`` inside) or
evaluations (``trials.jsonl`` inside). The chain is deterministic under its seeds on one
machine and library stack, so a rerun should match its reference bit for bit; this says
whether it did and, where not, where the two first part:

=====  ====================================================================================
data   the dataset each run trained on (``reproduce.json``'s ``data``): episode records and
       every array, episode by episode, bytes compared; per key, the first episode differing
train  each model (``train/<variant>/latest``): its config, then its tensors compared exactly;
       how many differ and the largest absolute difference
eval   each method's trial records (``eval/<method>/trials.jsonl``) by trial id, apart from the
       wall-clock fields and the method's name; which fields differ in how many trials, and
       whose success flips
=====  ====================================================================================

Exit status as ``diff``'s: 0 when every stage both hold is the same, 1 when one differs, 2 on
bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spacedex.errors import InputError, run_job
from spacedex.io import atomic_write_json, read_jsonl

STAGES = ("data", "train", "eval")
WEIGHTS = "model.safetensors"
TRIALS = "trials.jsonl"


def diff_datasets(a: str | Path, b: str | Path, progress: bool = False) -> dict[str, Any]:
    """Episode records and arrays of two datasets over their common episodes."""
    from tqdm.auto import tqdm

    from spacedex.data.reader import DatasetReader

    ra, rb = DatasetReader(a), DatasetReader(b)
    n = min(ra.n_episodes, rb.n_episodes)
    out: dict[str, Any] = {"a": str(a), "b": str(b), "episodes": [ra.n_episodes, rb.n_episodes]}
    if ra.image_size != rb.image_size:
        out |= {"same": False, "image_size": [ra.image_size, rb.image_size]}
        return out
    records = [i for i in range(n) if ra.episodes[i] != rb.episodes[i]]

    def length(r: DatasetReader, i: int) -> int:
        start, end = r.episode_range(i)
        return end - start

    lengths = [i for i in range(n) if length(ra, i) != length(rb, i)]
    skip = set(lengths)  # every key differs in shape there; the length list says so once
    first: dict[str, int] = {}
    count: Counter[str] = Counter()
    for i in tqdm(range(n), desc="data", unit="episode", disable=not progress):
        if i in skip:
            continue
        ea, eb = ra.episode(i), rb.episode(i)
        for key in ea:
            if ea[key].tobytes() != eb[key].tobytes():
                count[key] += 1
                first.setdefault(key, i)
    out |= {
        "same": ra.n_episodes == rb.n_episodes and not records and not lengths and not count,
        "keys": sorted(ra.arrays),
        "records_differ": records,
        "lengths_differ": lengths,
        "arrays_differ": {k: {"episodes": count[k], "first": first[k]} for k in sorted(count)},
    }
    return out


def diff_weights(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Config and tensors of two checkpoints (directories holding config.json + weights)."""
    import torch
    from safetensors.torch import load_file

    fa, fb = _weights(Path(a)), _weights(Path(b))
    ta, tb = load_file(fa), load_file(fb)
    names = sorted(set(ta) & set(tb))
    differ, max_abs = [], 0.0
    for name in names:
        x, y = ta[name], tb[name]
        if x.shape != y.shape or x.dtype != y.dtype:
            differ.append(name)
            max_abs = float("inf")
        elif not torch.equal(x, y):
            differ.append(name)
            max_abs = max(max_abs, float((x.double() - y.double()).abs().max()))
    ca, cb = (json.loads((f.parent / "config.json").read_text()) for f in (fa, fb))
    only = sorted(set(ta) ^ set(tb))
    return {
        "a": str(fa),
        "b": str(fb),
        "same": not differ and not only and ca == cb,
        "config_same": ca == cb,
        "tensors": [len(ta), len(tb)],
        "only_in_one": only,
        "tensors_differ": len(differ),
        "first_differing": differ[0] if differ else None,
        "max_abs_diff": max_abs,
    }


def diff_evaluations(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Trial records of two evaluation directories, by trial id, apart from wall-clock fields
    and the method's name (a label the user chose)."""
    from spacedex.evaluation.trial import without_wall_clock

    ra, rb = (_records(Path(d)) for d in (a, b))
    common = [t for t in ra if t in rb]
    fields: Counter[str] = Counter()
    differ, flips = [], []
    for t in common:
        x, y = (without_wall_clock(r[t]) | {"method": None} for r in (ra, rb))
        keys = sorted(k for k in x.keys() | y.keys() if x.get(k) != y.get(k))
        if keys:
            differ.append(t)
            fields.update(keys)
        if bool(x.get("success")) != bool(y.get("success")):
            flips.append({"trial_id": t, "a": bool(x.get("success")), "b": bool(y.get("success"))})
    only = sorted(set(ra) ^ set(rb))
    return {
        "a": str(a),
        "b": str(b),
        "same": not differ and not only,
        "trials": [len(ra), len(rb)],
        "successes": [sum(bool(r.get("success")) for r in d.values()) for d in (ra, rb)],
        "only_in_one": only,
        "trials_differ": len(differ),
        "first_differing": differ[0] if differ else None,
        "fields_differ": dict(fields.most_common()),
        "success_flips": flips,
    }


def _weights(d: Path) -> Path:
    for f in (d / WEIGHTS, d / "latest" / WEIGHTS):
        if f.is_file():
            return f
    raise InputError(f"{d} is not a checkpoint: neither {WEIGHTS} nor latest/{WEIGHTS} in it")


def _records(d: Path) -> dict[str, dict[str, Any]]:
    path = d / TRIALS
    if not path.is_file():
        raise InputError(f"{d} is not an evaluation directory: {path} does not exist")
    # A resumed evaluation appends; a trial recorded twice counts as its last record.
    return {r["trial_id"]: r for r in read_jsonl(path)}


def _kind(d: Path) -> str:
    if not d.is_dir():
        raise InputError(f"{d} is not a directory")
    if (d / "dataset.zarr").is_dir():
        return "data"
    if _has_weights(d):
        return "train"
    if (d / TRIALS).is_file():
        return "eval"
    if any((d / s).is_dir() for s in ("data", "train", "eval")):
        return "reproduce"
    raise InputError(
        f"{d} holds no run: expected a reproduce directory (data/, train/, eval/), a dataset "
        f"(dataset.zarr), a checkpoint ({WEIGHTS}) or an evaluation ({TRIALS})"
    )


def _data_dir(run: Path) -> Path:
    """The dataset a reproduce run trained on: its own data/ or the --data it was given."""
    from spacedex.reproduce import PLAN_FILE

    plan = run / PLAN_FILE
    given = json.loads(plan.read_text()).get("data") if plan.is_file() else None
    return Path(given) if given and Path(given).is_dir() else run / "data"


def _parts(run: Path, stage: str) -> dict[str, Path]:
    """The stage's parts of a reproduce directory, by name (a model variant, a method)."""
    if stage == "data":
        d = _data_dir(run)
        return {"dataset": d} if (d / "dataset.zarr").is_dir() else {}
    root = run / stage
    if not root.is_dir():
        return {}
    holds = _has_weights if stage == "train" else (lambda p: (p / TRIALS).is_file())
    return {p.name: p for p in sorted(root.iterdir()) if p.is_dir() and holds(p)}


def _has_weights(d: Path) -> bool:
    return (d / WEIGHTS).is_file() or (d / "latest" / WEIGHTS).is_file()


def diff_runs(
    a: str | Path, b: str | Path, stages: Sequence[str] = STAGES, progress: bool = False
) -> dict[str, Any]:
    """Each stage's parts compared: ``{stage: {part: diff}}``, plus ``same`` and what is unpaired."""
    a, b = Path(a), Path(b)
    ka, kb = _kind(a), _kind(b)
    if ka != kb:
        raise InputError(f"{a} is a {ka} directory but {b} is a {kb} one; compare like with like")
    if ka == "reproduce":
        pairs = {s: (_parts(a, s), _parts(b, s)) for s in STAGES if s in stages}
    else:
        name = {"data": "dataset", "train": a.name, "eval": a.name}[ka]
        pairs = {ka: ({name: a}, {name: b})}
    diff = {"data": diff_datasets, "train": diff_weights, "eval": diff_evaluations}
    out: dict[str, Any] = {"a": str(a), "b": str(b), "stages": {}, "unpaired": {}}
    for stage, (pa, pb) in pairs.items():
        kwargs = {"progress": progress} if stage == "data" else {}
        out["stages"][stage] = {n: diff[stage](pa[n], pb[n], **kwargs) for n in pa if n in pb}
        unpaired = {"a": sorted(set(pa) - set(pb)), "b": sorted(set(pb) - set(pa))}
        if unpaired["a"] or unpaired["b"]:
            out["unpaired"][stage] = unpaired
    compared = [d for s in out["stages"].values() for d in s.values()]
    if not compared:
        raise InputError(f"{a} and {b} hold no stage in common to compare (stages {list(stages)})")
    out["same"] = all(d["same"] for d in compared) and not out["unpaired"]
    return out


def render(result: dict[str, Any]) -> str:
    """One line per compared part, then what only one side holds."""
    lines = [f"A = {result['a']}", f"B = {result['b']}"]
    for stage, parts in result["stages"].items():
        for name, d in parts.items():
            lines.append(f"{stage:5s}  {name}: {_summary(stage, d)}")
    for stage, sides in result["unpaired"].items():
        for side, names in sides.items():
            if names:
                lines.append(f"{stage:5s}  only {side.upper()} holds {', '.join(names)}")
    lines.append("same" if result["same"] else "differ")
    return "\n".join(lines)


def _summary(stage: str, d: dict[str, Any]) -> str:
    if stage == "data":
        na, nb = d["episodes"]
        head = f"{na} episodes" if na == nb else f"{na} vs {nb} episodes"
        if "image_size" in d:
            return f"{head}; image sizes {d['image_size']} differ, arrays not compared"
        if d["same"]:
            return f"same ({head}, {len(d['keys'])} arrays and the records byte for byte)"
        bits = [f"{k} in {v['episodes']} (first episode {v['first']})" for k, v in d["arrays_differ"].items()]  # fmt: skip
        if d["records_differ"]:
            bits.insert(0, f"records of {len(d['records_differ'])} (first {d['records_differ'][0]})")  # fmt: skip
        if d["lengths_differ"]:
            bits.insert(0, f"lengths of {len(d['lengths_differ'])} (first {d['lengths_differ'][0]})")  # fmt: skip
        return f"differ ({head}): " + ", ".join(bits or ["episode counts only"])
    if stage == "train":
        n = d["tensors"][0]
        if d["same"]:
            return f"same ({n} tensors bit for bit, same config)"
        bits = [] if d["config_same"] else ["configs differ"]
        if d["tensors_differ"]:
            bits.append(
                f"{d['tensors_differ']} of {n} tensors (first {d['first_differing']}), "
                f"max |a-b| {d['max_abs_diff']:.3g}"
            )
        if d["only_in_one"]:
            bits.append(f"{len(d['only_in_one'])} tensors in one only")
        return "differ: " + ", ".join(bits)
    sa, sb = d["successes"]
    head = f"{d['trials'][0]} trials, {sa} vs {sb} successes"
    if d["same"]:
        return f"same ({head}; records equal apart from wall-clock fields)"
    bits = [f"{d['trials_differ']} trials differ (first {d['first_differing']})"]
    if d["fields_differ"]:
        top = list(d["fields_differ"].items())[:5]
        bits.append("in " + ", ".join(f"{k} {v}" for k, v in top))
    if d["success_flips"]:
        bits.append(f"success flips in {len(d['success_flips'])}")
    if d["only_in_one"]:
        bits.append(f"{len(d['only_in_one'])} trials in one only")
    return f"differ ({head}): " + "; ".join(bits)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="spacedex diff-runs", description=__doc__.splitlines()[0].split(": ", 1)[1]
    )
    p.add_argument("a", help="reference run (reproduce dir, dataset, checkpoint or evaluation)")
    p.add_argument("b", help="the run to check against it, of the same kind")
    p.add_argument("--stages", default=",".join(STAGES), help="comma list of data,train,eval")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the full diff here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)

    def job() -> bool:
        stages = [s.strip() for s in args.stages.split(",") if s.strip()]
        bad = [s for s in stages if s not in STAGES]
        if bad or not stages:
            raise InputError(f"--stages {args.stages!r}: unknown {bad}; expected some of {list(STAGES)}")  # fmt: skip
        result = diff_runs(args.a, args.b, stages, progress=not args.no_progress)
        if args.json:
            atomic_write_json(args.json, result)
        print(render(result))
        return result["same"]

    code, same = run_job("spacedex diff-runs", job, interrupted="nothing was written")
    return code if code else 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
