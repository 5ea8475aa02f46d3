"""``spacedex dataset-info DIR [--json] [--verify]``: what a dataset holds.

Counts (episodes, frames, successes, recovery demos), the object splits and flags, episodes per
category and layer, stored array shapes / dtypes / chunks, resolution, control rate, schema
version, robot signature, and the collection log's attempts when there is one. ``--verify``
also checks every chunk file's presence, size and crc32 against the chunk index
(``spacedex.data.integrity``) and decodes every stored chunk, so damage is found now rather
than mid-training.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.data.reader import DatasetReader
from spacedex.data.schema import CATEGORIES, SCHEMA_VERSION, STATS_NAME, ZARR_NAME
from spacedex.errors import InputError, SpaceDexError
from spacedex.expert.collect import LOG_NAME, read_settings


def _group(episodes: list[dict], key: str, keys=None) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for k in keys or sorted({str(m[key]) for m in episodes}):
        eps = [m for m in episodes if str(m[key]) == str(k)]
        out[str(k)] = {
            "episodes": len(eps),
            "successes": sum(bool(m["success"]) for m in eps),
            "recovery": sum(m.get("perturbation") is not None for m in eps),
        }
    return out


def _disk_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def dataset_info(directory: str | os.PathLike, verify: bool = False) -> dict[str, Any]:
    from spacedex.io import read_jsonl

    directory = Path(directory)
    r = DatasetReader(directory)
    if verify:
        r.verify()
    eps = r.episodes
    lengths = np.diff(np.concatenate([[0], r.episode_ends])) if r.n_episodes else np.zeros(0)
    n_ok = sum(bool(m["success"]) for m in eps)
    perturbations = collections.Counter(m["perturbation"] for m in eps if m["perturbation"])
    info: dict[str, Any] = {
        "directory": str(directory),
        "schema_version": SCHEMA_VERSION,
        "resolution": r.image_size,
        "control_hz": r.control_hz,
        "robot": r.robot,
        "episodes": r.n_episodes,
        "frames": r.n_frames,
        "duration_s": round(r.n_frames / r.control_hz, 2),
        "episode_length": (
            {"min": int(lengths.min()), "mean": round(float(lengths.mean()), 1),
             "max": int(lengths.max())} if len(lengths) else None
        ),  # fmt: skip
        "successes": n_ok,
        "failures": r.n_episodes - n_ok,
        "recovery_episodes": sum(perturbations.values()),
        "flags": {
            "training": n_ok,  # SequenceDataset's default filter (include_failures=False)
            "excluded_failures": r.n_episodes - n_ok,
            "perturbation": dict(sorted(perturbations.items())),
            "recovery_successes": sum(bool(m["success"]) for m in eps if m["perturbation"]),
        },
        "splits": dict(sorted(collections.Counter(m.get("split", "unknown") for m in eps).items())),
        "by_category": _group(eps, "category", [c for c in CATEGORIES if any(m["category"] == c for m in eps)]),
        "by_layer": _group(eps, "layer"),
        "arrays": {
            f"data/{k}": {"shape": list(a.shape), "dtype": str(a.dtype), "chunks": list(a.chunks)}
            for k, a in r.arrays.items()
        },
        "stats": (directory / STATS_NAME).is_file(),
        "bytes_on_disk": _disk_bytes(directory / ZARR_NAME),
        "chunk_index": r.chunk_index is not None,  # False: written before it, presence only
        "verified": verify,
    }  # fmt: skip
    log = read_jsonl(directory / LOG_NAME)
    if log:
        ok = sum(bool(x["success"]) for x in log)
        info["collection"] = {
            "attempts": len(log),
            "successes": ok,
            "success_rate": round(ok / len(log), 4),
            "failures": dict(
                collections.Counter(x.get("failure") for x in log if not x["success"])
            ),
        }
    try:
        settings: dict[str, Any] | str = read_settings(directory)
    except InputError:
        settings = "unreadable"  # shown, not raised: the dataset itself may be fine
    if settings:
        info.setdefault("collection", {})["settings"] = settings
    return info


def print_rich(info: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    con.print(f"[bold]{info['directory']}[/bold]  schema v{info['schema_version']}, "
              f"{info['resolution']} px, {info['control_hz']:g} Hz")  # fmt: skip
    robot = info["robot"] or {}
    con.print(f"robot: {robot.get('n_joints', '?')} joints, tactile {robot.get('tactile', '?')}, "
              f"signature {robot.get('signature', 'none')}")  # fmt: skip
    length = info["episode_length"] or {}
    con.print(
        f"{info['episodes']} episodes, {info['frames']} frames ({info['duration_s']} s; length "
        f"{length.get('min', '-')}/{length.get('mean', '-')}/{length.get('max', '-')} min/mean/max)"
    )
    flags = info["flags"]
    con.print(
        f"successes {info['successes']}, failures {info['failures']} (excluded from training), "
        f"recovery {info['recovery_episodes']} {flags['perturbation'] or ''}; splits "
        f"{info['splits']}"
    )
    if "collection" in info and "attempts" in info["collection"]:
        c = info["collection"]
        con.print(f"collection: {c['attempts']} attempts, success rate {c['success_rate']:.1%}, "
                  f"failures {c['failures']}")  # fmt: skip
    for title, key in (("category", "by_category"), ("layer", "by_layer")):
        t = Table(title=f"by {title}")
        for col in (title, "episodes", "successes", "recovery"):
            t.add_column(col, justify="right" if col != title else "left")
        for k, v in info[key].items():
            t.add_row(k, str(v["episodes"]), str(v["successes"]), str(v["recovery"]))
        con.print(t)
    t = Table(title="arrays")
    for col in ("key", "shape", "dtype", "chunks"):
        t.add_column(col)
    for k, v in info["arrays"].items():
        t.add_row(k, str(tuple(v["shape"])), v["dtype"], str(tuple(v["chunks"])))
    con.print(t)
    con.print(f"{info['bytes_on_disk'] / 1e6:.1f} MB on disk; stats: "
              f"{'yes' if info['stats'] else 'not yet'}"
              + ("" if info["chunk_index"] else "; no chunk index (older dataset)")
              + ("; every chunk checked and decoded" if info["verified"] else ""))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="spacedex dataset-info", description=__doc__.splitlines()[0])
    p.add_argument("dir", help="dataset directory (holds dataset.zarr)")
    p.add_argument("--json", action="store_true", help="machine-readable JSON")
    p.add_argument(
        "--verify",
        action="store_true",
        help="check every chunk against the chunk index and decode it",
    )
    a = p.parse_args(argv)
    try:
        info = dataset_info(a.dir, verify=a.verify)
    except SpaceDexError as e:
        print(f"spacedex dataset-info: error: {e}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(info, indent=2))
    else:
        print_rich(info)
    return 0
