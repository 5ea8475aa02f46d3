"""Diagnostic: rerun chosen trials of a stored evaluation with some agent settings changed.

    python tools/rerun_trials.py EVAL_DIR OUT.jsonl 5,13,63 [--agent-set KEY=VALUE ...]

EVAL_DIR is a ``spacedex eval`` output; its ``config.json`` gives the policy, the trial set and
every setting, and ``--agent-set`` (JSON values) changes AgentConfig fields on top. The trials
named by index run one after another in this process (one torch thread) and their records are
appended to OUT.jsonl, so a rerun skips those already there. Each printed line compares a
trial with its stored record: success, sub-task outcomes, steps. For an agent setting that
acts only on some trials (say, once the lift hold engages on a blocker), the rest take the
same path step for step, so rerunning the affected trials and one control is enough to
measure it; a full ``spacedex eval`` is the check that counts. docs/reproduce.md
("Twenty-second session") used it for ``aside_on_hold``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.config import parse_overrides
from spacedex.errors import InputError
from spacedex.evaluation.config import EvalConfig
from spacedex.evaluation.runner import TrialWorker, load_records
from spacedex.evaluation.seeds import resolve_trials
from spacedex.io import append_jsonl, read_jsonl


def _outcome(r: dict) -> str:
    subs = ", ".join(s["outcome"] for s in r["subtasks"])
    return f"{'success' if r['success'] else r['failure']} [{subs}] in {r['steps']} steps"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("eval_dir", type=Path)
    p.add_argument("out", type=Path, help="JSONL file the records are appended to")
    p.add_argument("trials", help="comma list of trial indices")
    p.add_argument("--agent-set", action="append", default=[], metavar="KEY=VALUE")
    a = p.parse_args()
    config = a.eval_dir / "config.json"
    if not config.is_file():
        raise InputError(f"{a.eval_dir} holds no config.json: not a spacedex eval directory")
    stored = json.loads(config.read_text())["config"]
    stored["agent"] = {**stored["agent"], **parse_overrides(a.agent_set)}
    cfg = EvalConfig.from_dict(stored)
    _, specs = resolve_trials(cfg.seed_set, cfg.seeds, cfg.split, cfg.trials)
    try:
        wanted = {int(t) for t in a.trials.split(",") if t.strip()}
    except ValueError:
        raise InputError(
            f"trials {a.trials!r}: expected a comma list of indices, e.g. 1,5,63"
        ) from None
    unknown = wanted - {s.index for s in specs}
    if unknown:
        raise InputError(f"trials {sorted(unknown)} are not in {cfg.seed_set or cfg.seeds}")
    before = {r["index"]: r for r in load_records(a.eval_dir)}
    done = {r["index"] for r in read_jsonl(a.out)} if a.out.exists() else set()
    worker = TrialWorker(cfg, threads=1)
    try:
        for spec in specs:
            if spec.index not in wanted or spec.index in done:
                continue
            rec = worker.run(spec, None)
            append_jsonl(a.out, rec)
            old = before.get(spec.index)
            was = _outcome(old) if old else "not in the stored run"
            print(
                json.dumps({"index": spec.index, "now": _outcome(rec), "stored": was}), flush=True
            )
    finally:
        worker.close()


if __name__ == "__main__":
    main()
