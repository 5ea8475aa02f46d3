"""Success of evaluation runs by shelf (held-out vs train shelves) and by whether the target
started blocked, on the trials they share; with two runs, the trials each one alone won.

    python tools/shelf_split.py EVAL_DIR [EVAL_DIR ...]

Reads each run's ``trials.jsonl`` (runs finished before the eval report printed this split
have only that). docs/reproduce.md, "Twenty-seventh session", reports it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from spacedex.evaluation.runner import load_records
from spacedex.sim.shelf import variants_for

HELD_OUT = {v.name for v in variants_for("unseen")}


def group(r: dict) -> tuple[str, str]:
    shelf = "held-out shelf" if r["shelf_variant"] in HELD_OUT else "train shelves"
    return shelf, "blocked" if r["occluded"] else "unblocked"


def main(dirs: list[str]) -> int:
    if not dirs:
        print(__doc__)
        return 2
    runs = {Path(d).name: {r["trial_id"]: r for r in load_records(d)} for d in dirs}
    common = sorted(set.intersection(*(set(r) for r in runs.values())))
    first = next(iter(runs.values()))
    groups = sorted({group(first[t]) for t in common})
    print(f"{len(common)} trials in common")
    print("| run | " + " | ".join(f"{s}, {b}" for s, b in groups) + " | all |")
    print("|---" * (len(groups) + 2) + "|")
    for name, recs in runs.items():
        cells = []
        for g in groups:
            ids = [t for t in common if group(first[t]) == g]
            cells.append(f"{sum(bool(recs[t]['success']) for t in ids)} / {len(ids)}")
        won = sum(bool(recs[t]["success"]) for t in common)
        print(f"| {name} | " + " | ".join(cells) + f" | {won} / {len(common)} |")
    if len(runs) == 2:
        (a, ra), (b, rb) = runs.items()
        for shelf in sorted({g[0] for g in groups}):
            ids = [t for t in common if group(first[t])[0] == shelf]
            a_only = sum(bool(ra[t]["success"]) and not rb[t]["success"] for t in ids)
            b_only = sum(bool(rb[t]["success"]) and not ra[t]["success"] for t in ids)
            print(f"{shelf}: {a} alone {a_only}, {b} alone {b_only}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
