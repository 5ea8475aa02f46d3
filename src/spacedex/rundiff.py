"""``spacedex diff-runs A B``: where two runs differ, stage by stage.

    spacedex diff-runs A B [--stages data,train,eval] [--json FILE] [--no-progress]
    spacedex diff-runs A --fingerprint FILE        # keep A's digests to check a rerun later

A and B are two ``spacedex reproduce`` directories, or two of one kind of its parts: datasets
(``dataset.zarr`` inside), checkpoints (``model.safetensors`` or ``latest/`` inside) or
evaluations (``trials.jsonl`` inside). Either may instead be a fingerprint that
``--fingerprint`` wrote: the run's digests (a few hundred kB for a 320-demo chain), so a rerun
can be checked after the reference's directory is gone, or on another machine. The chain is
deterministic under its seeds on one machine and library stack, so a rerun should match its
reference bit for bit; this says whether it did and, where not, where the two first part:

=====  ====================================================================================
data   the dataset each run trained on (``reproduce.json``'s ``data``): episode records and
       every array, episode by episode; per key, the first episode differing
train  each model (``train/<variant>/latest``): its config, then its tensors bit for bit;
       how many differ and, when both checkpoints are at hand, the largest absolute difference
eval   each method's trial records (``eval/<method>/trials.jsonl``) by trial id, apart from the
       wall-clock fields and the method's name; which fields differ in how many trials, and
       whose success flips
=====  ====================================================================================

Both sides are reduced to the same digests (blake2b of each array's dtype, shape and bytes, of
each tensor, of each record field) and the digests compared, so a directory and a fingerprint
compare exactly as two directories do. Each part also keeps the machine fields of its
``provenance.jsonl``, and a part made on machines (or library versions) that differ says so
under its line. Exit status as ``diff``'s: 0 when every stage both hold is the same, 1 when one
differs, 2 on bad input.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spacedex.errors import InputError, run_job
from spacedex.io import atomic_write_json, atomic_write_text, read_jsonl
from spacedex.outputs import check_output_file
from spacedex.provenance import MACHINE_FIELDS, machine_differences, read_provenance

STAGES = ("data", "train", "eval")
WEIGHTS = "model.safetensors"
TRIALS = "trials.jsonl"
FORMAT = "spacedex-run-fingerprint/1"


def _digest(*parts: bytes) -> str:
    h = hashlib.blake2b(digest_size=8)
    for part in parts:
        h.update(len(part).to_bytes(8, "little"))  # so (ab, c) and (a, bc) differ
        h.update(part)
    return h.hexdigest()


def _json_digest(value: Any) -> str:
    return _digest(json.dumps(value, sort_keys=True, default=str).encode())


# -- digests of one part ----------------------------------------------------------------------
def _ran_on(d: Path) -> list[dict[str, Any]]:
    """The machine fields of each start that wrote the part (its provenance.jsonl; a
    ``latest/`` checkpoint's is its training run's), so that a difference in the data can be
    read beside a difference in where it was made. Empty where none was recorded."""
    for where in (d, d.parent) if d.name == "latest" else (d,):
        if starts := read_provenance(where):
            return [{k: r[k] for k in MACHINE_FIELDS if r.get(k) is not None} for r in starts]
    return []


def fingerprint_dataset(d: str | Path, progress: bool = False) -> dict[str, Any]:
    """Per episode: its length, its record's digest and each array's digest."""
    from tqdm.auto import tqdm

    from spacedex.data.reader import DatasetReader

    r = DatasetReader(d)
    keys = sorted(r.arrays)
    lengths, records, arrays = [], [], {k: [] for k in keys}
    for i in tqdm(range(r.n_episodes), desc=f"data {d}", unit="episode", disable=not progress):
        start, end = r.episode_range(i)
        lengths.append(end - start)
        records.append(_json_digest(r.episodes[i]))
        for k, a in r.episode(i, tuple(keys)).items():
            arrays[k].append(_digest(str(a.dtype).encode(), str(a.shape).encode(), a.tobytes()))
    return {
        "image_size": r.image_size,
        "lengths": lengths,
        "records": records,
        "arrays": arrays,
        "ran_on": _ran_on(Path(d)),
    }


def fingerprint_weights(d: str | Path) -> dict[str, Any]:
    """The checkpoint's config and each tensor's digest (dtype, shape, bytes)."""
    import torch
    from safetensors.torch import load_file

    f = _weights(Path(d))
    tensors = {}
    for name, t in sorted(load_file(f).items()):
        raw = t.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes()
        tensors[name] = _digest(str(t.dtype).encode(), str(tuple(t.shape)).encode(), raw)
    config = json.loads((f.parent / "config.json").read_text())
    return {"path": str(f), "config": config, "tensors": tensors, "ran_on": _ran_on(Path(d))}


def fingerprint_evaluation(d: str | Path) -> dict[str, Any]:
    """Per trial: its success and a digest of each field, wall-clock fields and method left out."""
    from spacedex.evaluation.trial import without_wall_clock

    trials, success = {}, {}
    for t, r in _records(Path(d)).items():
        kept = without_wall_clock(r)
        kept.pop("method", None)  # a label the user chose
        trials[t] = {k: _json_digest(v)[:8] for k, v in sorted(kept.items())}
        success[t] = bool(r.get("success"))
    return {"trials": trials, "success": success, "ran_on": _ran_on(Path(d))}


# -- comparisons of two parts' digests ------------------------------------------------------------
def compare_datasets(fa: dict[str, Any], fb: dict[str, Any]) -> dict[str, Any]:
    """Episode records and arrays over the common episodes; a longer or shorter episode is
    named once, not as every key differing."""
    na, nb = len(fa["lengths"]), len(fb["lengths"])
    out: dict[str, Any] = {"episodes": [na, nb]}
    if fa["image_size"] != fb["image_size"]:
        return out | {"same": False, "image_size": [fa["image_size"], fb["image_size"]]}
    n = min(na, nb)
    records = [i for i in range(n) if fa["records"][i] != fb["records"][i]]
    lengths = [i for i in range(n) if fa["lengths"][i] != fb["lengths"][i]]
    changed = set(lengths)  # every key differs where a length does; named there once
    paired = [i for i in range(n) if i not in changed]
    keys = sorted(set(fa["arrays"]) & set(fb["arrays"]))
    differ = {}
    for k in keys:
        eps = [i for i in paired if fa["arrays"][k][i] != fb["arrays"][k][i]]
        if eps:
            differ[k] = {"episodes": len(eps), "first": eps[0]}
    only = sorted(set(fa["arrays"]) ^ set(fb["arrays"]))
    return out | {
        "same": na == nb and not records and not lengths and not differ and not only,
        "keys": keys,
        "keys_only_in_one": only,
        "records_differ": records,
        "lengths_differ": lengths,
        "arrays_differ": differ,
    }


def compare_weights(fa: dict[str, Any], fb: dict[str, Any]) -> dict[str, Any]:
    ta, tb = fa["tensors"], fb["tensors"]
    differ = [n for n in sorted(set(ta) & set(tb)) if ta[n] != tb[n]]
    only = sorted(set(ta) ^ set(tb))
    config_same = fa["config"] == fb["config"]
    return {
        "same": not differ and not only and config_same,
        "config_same": config_same,
        "tensors": [len(ta), len(tb)],
        "only_in_one": only,
        "tensors_differ": len(differ),
        "first_differing": differ[0] if differ else None,
        "differing": differ,
        "max_abs_diff": None,  # known only with both checkpoints at hand (diff_weights)
    }


def compare_evaluations(fa: dict[str, Any], fb: dict[str, Any]) -> dict[str, Any]:
    ta, tb = fa["trials"], fb["trials"]
    common = [t for t in ta if t in tb]
    fields: Counter[str] = Counter()
    differ, flips = [], []
    for t in common:
        x, y = ta[t], tb[t]
        keys = sorted(k for k in x.keys() | y.keys() if x.get(k) != y.get(k))
        if keys:
            differ.append(t)
            fields.update(keys)
        if fa["success"][t] != fb["success"][t]:
            flips.append({"trial_id": t, "a": fa["success"][t], "b": fb["success"][t]})
    only = sorted(set(ta) ^ set(tb))
    return {
        "same": not differ and not only,
        "trials": [len(ta), len(tb)],
        "successes": [sum(f["success"].values()) for f in (fa, fb)],
        "only_in_one": only,
        "trials_differ": len(differ),
        "first_differing": differ[0] if differ else None,
        "fields_differ": dict(fields.most_common()),
        "success_flips": flips,
    }


# -- two parts at hand ------------------------------------------------------------------------------
def diff_datasets(a: str | Path, b: str | Path, progress: bool = False) -> dict[str, Any]:
    """Episode records and arrays of two datasets over their common episodes."""
    fa, fb = (fingerprint_dataset(d, progress) for d in (a, b))
    return {"a": str(a), "b": str(b)} | compare_datasets(fa, fb)


def diff_weights(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Config and tensors of two checkpoints, with the largest difference where they differ."""
    fa, fb = fingerprint_weights(a), fingerprint_weights(b)
    d = compare_weights(fa, fb)
    return {"a": fa["path"], "b": fb["path"]} | d | _max_abs(fa, fb, d["differing"])


def diff_evaluations(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Trial records of two evaluation directories, by trial id, apart from wall-clock fields
    and the method's name."""
    return {"a": str(a), "b": str(b)} | compare_evaluations(
        fingerprint_evaluation(a), fingerprint_evaluation(b)
    )


def _max_abs(fa: dict[str, Any], fb: dict[str, Any], differ: list[str]) -> dict[str, Any]:
    """The largest |a - b| over the tensors whose digests differ (inf where shapes differ)."""
    from safetensors.torch import load_file

    if not differ:
        return {"max_abs_diff": 0.0}
    ta, tb = load_file(fa["path"]), load_file(fb["path"])
    worst = 0.0
    for n in differ:
        x, y = ta[n], tb[n]
        same_kind = x.shape == y.shape and x.dtype == y.dtype
        worst = max(worst, float((x.double() - y.double()).abs().max()) if same_kind else float("inf"))  # fmt: skip
    return {"max_abs_diff": worst}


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


_FINGERPRINT = {"data": fingerprint_dataset, "train": fingerprint_weights, "eval": fingerprint_evaluation}  # fmt: skip
_KIND_NAMES = {"data": "a dataset", "train": "a checkpoint", "eval": "an evaluation", "reproduce": "a reproduce run"}  # fmt: skip
_COMPARE = {"data": compare_datasets, "train": compare_weights, "eval": compare_evaluations}


def fingerprint(run: str | Path, stages: Sequence[str] = STAGES, progress: bool = False) -> dict[str, Any]:  # fmt: skip
    """A run's digests, stage by stage and part by part: what diff_runs compares."""
    run = Path(run)
    kind = _kind(run)
    if kind == "reproduce":
        parts = {s: _parts(run, s) for s in STAGES if s in stages}
    else:
        parts = {kind: {"dataset" if kind == "data" else run.name: run}}
    digests = {
        stage: {n: _FINGERPRINT[stage](d, **({"progress": progress} if stage == "data" else {}))
                for n, d in named.items()}
        for stage, named in parts.items()
    }  # fmt: skip
    return {"format": FORMAT, "source": str(run), "kind": kind, "stages": digests}


def _is_diff(path: Path) -> bool:
    """Whether ``path`` holds an earlier ``--json`` diff (which a rerun may replace)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and {"same", "stages"} <= set(data)


def _is_fingerprint(path: Path) -> bool:
    try:
        load_fingerprint(path)
    except InputError:
        return False
    return True


def load_fingerprint(path: str | Path) -> dict[str, Any]:
    try:
        fp = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{path} is neither a run directory nor a fingerprint: {e}") from None
    found = fp.get("format") if isinstance(fp, dict) else None
    if found != FORMAT:
        raise InputError(f"{path} is not a run fingerprint: format {found!r}, expected {FORMAT!r}")
    return fp


def diff_runs(
    a: str | Path, b: str | Path, stages: Sequence[str] = STAGES, progress: bool = False
) -> dict[str, Any]:
    """Each stage's parts compared: ``{stage: {part: diff}}``, plus ``same`` and what is unpaired.

    A and B are run directories (or parts) or fingerprints of them, in any mix."""
    a, b = Path(a), Path(b)
    loaded = {x: load_fingerprint(x) for x in (a, b) if x.is_file()}
    ka, kb = (loaded[x]["kind"] if x in loaded else _kind(x) for x in (a, b))
    if ka != kb:
        raise InputError(f"{a} is {_KIND_NAMES[ka]} but {b} is {_KIND_NAMES[kb]}; compare like with like")  # fmt: skip
    fa, fb = (loaded.get(x) or fingerprint(x, stages, progress) for x in (a, b))
    sa, sb = ({s: v for s, v in f["stages"].items() if s in stages} for f in (fa, fb))
    if ka != "reproduce":  # one part each side: paired whatever each is called
        (name,) = sa[ka]
        sb = {ka: {name: next(iter(sb[ka].values()))}}
    both_at_hand = not loaded
    out: dict[str, Any] = {"a": str(a), "b": str(b), "stages": {}, "unpaired": {}}
    for stage in [s for s in STAGES if s in sa or s in sb]:
        pa, pb = sa.get(stage, {}), sb.get(stage, {})
        out["stages"][stage] = {}
        for n in [n for n in pa if n in pb]:
            d = _COMPARE[stage](pa[n], pb[n])
            if stage == "train" and both_at_hand:
                d |= _max_abs(pa[n], pb[n], d["differing"])
            # Fingerprints written before 2026-12-22 hold no ran_on: nothing is said of them.
            sides = {"A": pa[n].get("ran_on") or [], "B": pb[n].get("ran_on") or []}
            d["machine_differences"] = machine_differences(sides)
            out["stages"][stage][n] = d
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
            if d.get("machine_differences"):
                lines.append(
                    f"{'':5s}    made on other machines: {'; '.join(d['machine_differences'])}"
                )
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
        if d["keys_only_in_one"]:
            bits.append(f"keys in one only: {', '.join(d['keys_only_in_one'])}")
        return f"differ ({head}): " + ", ".join(bits or ["episode counts only"])
    if stage == "train":
        n = d["tensors"][0]
        if d["same"]:
            return f"same ({n} tensors bit for bit, same config)"
        bits = [] if d["config_same"] else ["configs differ"]
        if d["tensors_differ"]:
            worst = d["max_abs_diff"]
            bits.append(
                f"{d['tensors_differ']} of {n} tensors (first {d['first_differing']})"
                + ("" if worst is None else f", max |a-b| {worst:.3g}")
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
    p.add_argument(
        "a",
        help="reference run (reproduce dir, dataset, checkpoint, evaluation) or its fingerprint",
    )
    p.add_argument("b", nargs="?", help="the run to check against it, of the same kind")
    p.add_argument("--stages", default=",".join(STAGES), help="comma list of data,train,eval")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the full diff here")
    p.add_argument(
        "--fingerprint", default=None, metavar="FILE", help="write A's digests here (B optional)"
    )
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)

    def job() -> bool:
        stages = [s.strip() for s in args.stages.split(",") if s.strip()]
        bad = [s for s in stages if s not in STAGES]
        if bad or not stages:
            raise InputError(f"--stages {args.stages!r}: unknown {bad}; expected some of {list(STAGES)}")  # fmt: skip
        if args.b is None and args.fingerprint is None:
            raise InputError("give B, the run to compare with A, or --fingerprint FILE to keep A's")
        if args.json:
            check_output_file(args.json, "--json", _is_diff)
        if args.fingerprint:
            if Path(args.a).is_file():
                raise InputError(f"{args.a} is a file; --fingerprint takes a run directory")
            check_output_file(args.fingerprint, "--fingerprint", _is_fingerprint)
            fp = fingerprint(args.a, stages, progress=not args.no_progress)
            # Compact: a 320-demo chain's digests are a few hundred kB.
            atomic_write_text(args.fingerprint, json.dumps(fp, separators=(",", ":")) + "\n")
            print(f"fingerprint of {args.a} ({', '.join(fp['stages'])}) written to {args.fingerprint}")  # fmt: skip
            if args.b is None:
                return True
            args.a = args.fingerprint  # A is read once
        result = diff_runs(args.a, args.b, stages, progress=not args.no_progress)
        if args.json:
            atomic_write_json(args.json, result)
        print(render(result))
        return result["same"]

    code, same = run_job("spacedex diff-runs", job, interrupted="nothing was written")
    return code if code else 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
