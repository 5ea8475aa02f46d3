"""``spacedex merge-datasets A B ... --out C``: datasets collected on different machines as one.

The sources must agree on what an episode is: the same image size and control rate, the same
robot signature (``schema.robot_layout``) and the same collection settings (their
``collect_config.json``: expert, split, resolution, step budget, recovery fraction, noise,
overrides); and no scene seed may be in two of them. The first conflict is named, with the two
datasets it is between, and nothing is written.

C's episodes are the sources' in scene-seed order (a source's own order for equal seeds), so
shards collected on disjoint seed ranges merge to what one collection over those seeds stores,
array for array. C gets the shared ``collect_config.json``, the sources' collection logs (in
seed order) and provenance, and fresh normalisation statistics. Episodes go through
``DatasetWriter`` one at a time, so a killed merge keeps every episode it committed, and the
same command again continues after the last one. C may also be extended by merging it again with
more shards of higher seeds; a C whose episodes are not the start of the merge is refused.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spacedex.data.reader import DatasetReader
from spacedex.data.schema import describe_robot
from spacedex.errors import InputError, run_json_job
from spacedex.io import append_jsonl, atomic_write_text, pin_settings, read_jsonl

COMMAND = "merge-datasets"
# Written by ``spacedex collect`` (spacedex.expert.collect, a layer above this one).
SETTINGS_NAME = "collect_config.json"
LOG_NAME = "collection_log.jsonl"
PROVENANCE_NAME = "provenance.jsonl"


def read_collect_settings(directory: Path) -> dict[str, Any] | None:
    """A dataset's collection settings, or None for one without them (written by hand, by
    DAgger, or before they were recorded)."""
    path = directory / SETTINGS_NAME
    if not path.is_file():
        return None
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as e:
        raise InputError(f"{path} cannot be read ({e})") from e


def _first_difference(a: dict[str, Any] | None, b: dict[str, Any] | None) -> str | None:
    if a == b:
        return None
    if a is None or b is None:
        return f"{SETTINGS_NAME} is {'missing' if a is None else 'present'} in one only"
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            return f"setting {k!r} is {a.get(k)!r} against {b.get(k)!r}"
    return None


def check_compatible(readers: Sequence[DatasetReader]) -> dict[str, Any] | None:
    """Refuse sources that disagree (image size, control rate, robot, settings) or share a
    seed, naming the first conflict; returns their common settings."""
    first = readers[0]
    settings = read_collect_settings(first.directory)
    owner_of: dict[int, Path] = {}
    for r in readers:
        pair = f"{first.directory} and {r.directory}"
        if r.image_size != first.image_size:
            raise InputError(f"{pair} differ: image_size {first.image_size} against {r.image_size}")
        if r.control_hz != first.control_hz:
            raise InputError(f"{pair} differ: control_hz {first.control_hz} against {r.control_hz}")
        if r.robot != first.robot:
            raise InputError(
                f"{pair} were collected for different robots: {describe_robot(first.robot)} "
                f"against {describe_robot(r.robot)}"
            )
        diff = _first_difference(settings, read_collect_settings(r.directory))
        if diff:
            raise InputError(f"{pair} were collected with different settings: {diff}")
        for seed in sorted({int(m["seed"]) for m in r.episodes}):
            other = owner_of.setdefault(seed, r.directory)
            if other != r.directory:
                raise InputError(
                    f"scene seed {seed} is in both {other} and {r.directory}: shards must "
                    "cover disjoint seed ranges"
                )
    return settings


def merge_plan(readers: Sequence[DatasetReader]) -> list[tuple[int, int]]:
    """(source, episode) pairs in the merged order: by seed, a source's order for ties."""
    pairs = [(s, i) for s, r in enumerate(readers) for i in range(r.n_episodes)]
    return sorted(pairs, key=lambda p: int(readers[p[0]].episodes[p[1]]["seed"]))


def _merged_log(sources: Sequence[Path]) -> str:
    records = [r for src in sources for r in read_jsonl(src / LOG_NAME)]
    records.sort(key=lambda r: int(r.get("seed", -1)))  # stable: a source's own order for ties
    return "".join(json.dumps(r) + "\n" for r in records)


def merge_datasets(
    sources: Sequence[str | Path], out: str | Path, progress: bool = True
) -> dict[str, Any]:
    """Merge ``sources`` into ``out`` (resumable); returns a summary."""
    from spacedex.outputs import output_directory

    sources = [Path(s) for s in sources]
    out = Path(out)
    if len(sources) < 2:
        raise InputError(f"merge-datasets needs at least two datasets, got {len(sources)}")
    for s in sources:
        if s.resolve() == out.resolve():
            raise InputError(f"--out {out} is one of the datasets being merged; give a new one")
    if len({s.resolve() for s in sources}) != len(sources):
        raise InputError("a dataset is named twice; each source once")
    readers = [DatasetReader(s) for s in sources]
    settings = check_compatible(readers)
    plan = merge_plan(readers)
    with output_directory(out, COMMAND):
        return _write(readers, plan, settings, out, progress)


def _write(
    readers: Sequence[DatasetReader],
    plan: list[tuple[int, int]],
    settings: dict[str, Any] | None,
    out: Path,
    progress: bool,
) -> dict[str, Any]:
    from tqdm import tqdm

    from spacedex.data.stats import load_stats
    from spacedex.data.writer import DatasetWriter
    from spacedex.provenance import log_provenance

    t0 = time.perf_counter()
    first = readers[0]
    sources = [str(r.directory.resolve()) for r in readers]
    if settings is not None:
        pin_settings(out / SETTINGS_NAME, settings)
    with DatasetWriter(out, first.image_size, first.control_hz, robot=first.robot) as w:
        done = list(w.root.attrs["episodes"][: w.n_episodes])
        want = [readers[s].episodes[i] for s, i in plan[: len(done)]]
        if done != want:
            raise InputError(
                f"--out {out} holds episodes this merge would not put there; give a new one"
            )
        if not done:  # the sources' starts, once, as the merged dataset's history
            for r in readers:
                for rec in read_jsonl(r.directory / PROVENANCE_NAME):
                    append_jsonl(out / PROVENANCE_NAME, {**rec, "dataset": str(r.directory)})
        log_provenance(out, merged_from=sources)
        bar = tqdm(
            total=len(plan), initial=len(done), desc="merge", unit="ep", disable=not progress
        )
        try:
            for s, i in plan[len(done) :]:
                w.add_episode(readers[s].episode(i), readers[s].episodes[i])
                bar.update(1)
        finally:
            bar.close()
        n_frames = w.n_frames
    atomic_write_text(out / LOG_NAME, _merged_log([r.directory for r in readers]))
    load_stats(out)
    return {
        "out": str(out),
        "sources": sources,
        "episodes": len(plan),
        "episodes_this_run": len(plan) - len(done),
        "frames": n_frames,
        "wall_s": round(time.perf_counter() - t0, 2),
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spacedex merge-datasets", description=__doc__.splitlines()[0])
    p.add_argument("datasets", nargs="+", metavar="DATASET", help="dataset directories to merge")
    p.add_argument("--out", required=True, help="the merged dataset (created; resumed if present)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = build_parser().parse_args(argv)
    return run_json_job(
        "spacedex merge-datasets", lambda: merge_datasets(a.datasets, a.out, not a.no_progress)
    )
