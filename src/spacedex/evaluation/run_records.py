"""What an evaluation directory holds, written and read back: ``config.json`` (the resolved
EvalConfig and trial list), ``trials.jsonl`` (one record per trial), ``errors.log``; the check
that a resume has the same settings, and :func:`adopt_evaluation`, which makes another
directory's trials this run's. See :mod:`spacedex.evaluation.runner` for the files' contract.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spacedex.errors import InputError
from spacedex.evaluation.config import EvalConfig, upgrade_identity
from spacedex.evaluation.policies import describe_policy
from spacedex.evaluation.seeds import resolve_trials
from spacedex.io import append_jsonl, atomic_write_json, atomic_write_text, read_jsonl
from spacedex.provenance import PROVENANCE_FILE, log_provenance, read_provenance

TRIALS_FILE = "trials.jsonl"
CONFIG_FILE = "config.json"
ERRORS_FILE = "errors.log"


def method_name(cfg: EvalConfig) -> str:
    return cfg.method or describe_policy(cfg.policy)


def _repair_jsonl(path: Path) -> None:
    """Drop a torn last line (a kill mid-write), so the next append starts on a fresh line."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        keep = data[: data.rfind(b"\n") + 1]
        atomic_write_text(path, keep.decode("utf-8"))


def _identity_diff(mine: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    """The EvalConfig identity fields whose values differ, sorted."""
    return sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))


def _check_same_run(out: Path, cfg: EvalConfig, trial_ids: Sequence[str]) -> None:
    path = out / CONFIG_FILE
    if not path.exists() or not load_records(out):
        return  # nothing recorded yet (e.g. a run refused before its first trial): start afresh
    old = json.loads(path.read_text())
    stored = old.get("identity")
    diff = _identity_diff(cfg.identity(), upgrade_identity(stored) if stored else {})
    if diff or old.get("trial_ids") != list(trial_ids):
        what = f"config fields {diff}" if diff else "trial list"
        raise InputError(
            f"{out} holds an evaluation with different settings ({what} differ); resume it with "
            "the same arguments or choose a new --out"
        )


def load_records(out: str | Path, trial_ids: Sequence[str] | None = None) -> list[dict]:
    """Finished records in ``out`` (the last one per trial), ordered by trial index."""
    by_id: dict[str, dict] = {}
    for r in read_jsonl(Path(out) / TRIALS_FILE):
        if "trial_id" in r:
            by_id[r["trial_id"]] = r
    if trial_ids is not None:
        by_id = {k: v for k, v in by_id.items() if k in set(trial_ids)}
    return sorted(by_id.values(), key=lambda r: r["index"])


def _log_error(out: Path, rec: dict[str, Any]) -> None:
    import datetime

    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    with open(out / ERRORS_FILE, "a", encoding="utf-8") as f:
        f.write(f"=== {stamp} trial {rec['index']} ({rec['trial_id']}): {rec['error']}\n")
        f.write(rec.get("traceback") or "(no traceback)\n")
        f.write("\n")


def _write_config(
    out: Path,
    cfg: EvalConfig,
    set_name: str,
    ids: Sequence[str],
    trial_range: tuple[int, int] | None = None,
) -> None:
    from spacedex.evaluation.shards import format_range

    atomic_write_json(
        out / CONFIG_FILE,
        {
            "identity": cfg.identity(),
            "config": cfg.to_dict(),
            "method": method_name(cfg),
            "seed_set": set_name,
            "trial_ids": list(ids),
            # A shard (--trial-range): these trials of the evaluation the identity names.
            **({"trial_range": format_range(trial_range)} if trial_range else {}),
            "sim_config": cfg.sim_config().to_dict(),
            # The planner the agent ran, resolved (its fault rates included).
            "planner_config": cfg.planner_config().to_dict(),
            **_perception_weights(cfg.planner_config()),
        },
    )


def _perception_weights(planner_cfg: Any) -> dict[str, Any]:
    """The learned segmenter's weights this run reads (path and digest), if it reads any."""
    masks = getattr(planner_cfg, "masks", None)
    if masks is None or not masks.uses_learned:
        return {}
    from spacedex.perception.learned import weights_identity

    return {"perception_weights": weights_identity(masks.learned_model)}


def same_policy(a: str, b: str) -> bool:
    """The same checkpoint, however its path is spelt (a hub id or "expert" as written)."""
    return a == b or (Path(a).exists() and Path(b).exists() and Path(a).samefile(b))


def adopt_evaluation(src: str | Path, out: str | Path, cfg: EvalConfig) -> int:
    """Copy the trials of the evaluation in ``src`` into ``out`` as ``cfg``'s run, so that
    ``evaluate(cfg, out)`` finds them done: an evaluation run by hand joins a report (spacedex
    ablate --reuse-eval) without running its trials again. ``src`` must have been run with
    ``cfg``'s settings on its trials; only the method's name may differ. Returns the number of
    trials adopted; ``src`` is left as it was."""
    import shutil

    src, out = Path(src), Path(out)
    set_name, specs = resolve_trials(cfg.seed_set, cfg.seeds, cfg.split, cfg.trials)
    ids = [s.trial_id for s in specs]
    records = load_records(src, ids)
    if not (src / CONFIG_FILE).is_file() or not records:
        raise InputError(
            f"{src} holds no evaluation of these trials ({CONFIG_FILE}, {TRIALS_FILE})"
        )
    if load_records(out):
        raise InputError(f"{out} already holds trials; adopt {src} into an empty directory")
    old = json.loads((src / CONFIG_FILE).read_text())
    theirs = upgrade_identity(old.get("identity") or {})
    mine = cfg.identity()
    diff = [
        k for k in _identity_diff(mine, theirs)
        if k != "method" and not (k == "policy" and same_policy(str(mine[k]), str(theirs.get(k))))
    ]  # fmt: skip
    if diff or old.get("trial_ids") != ids:
        what = f"config fields {diff}" if diff else "trial list"
        detail = "; ".join(f"{k}: {theirs.get(k)!r} there, {mine.get(k)!r} here" for k in diff)
        raise InputError(
            f"{src} was run with other settings ({what} differ{': ' if detail else ''}{detail})"
        )
    out.mkdir(parents=True, exist_ok=True)
    if (src / "videos").is_dir() and not (out / "videos").exists():
        shutil.copytree(src / "videos", out / "videos")  # records name them relative to the dir
    for rec in read_provenance(src):
        append_jsonl(out / PROVENANCE_FILE, rec)
    log_provenance(out, adopted_from=str(src.resolve()))
    _write_config(out, cfg, set_name, ids)
    name = method_name(cfg)
    text = "".join(json.dumps({**r, "method": name}) + "\n" for r in records)
    atomic_write_text(out / TRIALS_FILE, text)
    return len(records)


def _write_in_trial_order(path: Path, records: list[dict]) -> None:
    """Rewrite ``trials.jsonl`` as ``records`` (sorted, one per trial), atomically, if it differs."""
    text = "".join(json.dumps(r) + "\n" for r in records)
    if path.exists() and path.read_text(encoding="utf-8") != text:
        atomic_write_text(path, text)
