"""``spacedex collect``: run the scripted expert over seeds and append episodes to a dataset.

Every attempt, kept or not, is logged to ``DIR/collection_log.jsonl`` (seed, success, failure,
steps, perturbation). Episodes go through ``spacedex.data.DatasetWriter`` (zarr layout of
docs/CONTRACTS.md). Resuming: seeds already logged are skipped, so a killed and re-run
collection continues after the last complete episode and never duplicates a seed (the writer
itself drops a half-written episode). Normalisation stats are computed once at the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.errors import InputError, SpaceDexError
from spacedex.io import append_jsonl, read_jsonl

LOG_NAME = "collection_log.jsonl"
FRAME_KEYS = ("head_rgb", "head_mask", "wrist_rgb", "tactile_raw", "tactile", "proprio")


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    out: Path
    episodes: int
    split: str = "train"
    seed_start: int = 0
    seed_stop: int | None = None
    recovery_fraction: float = 0.05
    image_size: int = 128
    workers: int = 1
    keep_failures: bool = False
    max_steps: int = 300


def _parse_seeds(text: str) -> tuple[int, int | None]:
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a = int(parts[0]) if parts[0] else 0
        b = int(parts[1]) if parts[1] else None
    except ValueError:
        raise InputError(f"--seeds {text!r}: expected A:B with integers, e.g. 0:2000") from None
    if a < 0 or (b is not None and b <= a):
        raise InputError(f"--seeds {text!r}: expected 0 <= A < B")
    return a, b


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spacedex collect", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="dataset directory (created; resumed if present)")
    p.add_argument("--episodes", type=int, required=True, help="successful episodes to keep")
    p.add_argument("--split", default="train", help="object split: train or unseen")
    p.add_argument("--seeds", default="0:", help="scene seed range A:B (B exclusive, open)")
    p.add_argument("--recovery-fraction", type=float, default=0.05)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--keep-failures", action="store_true", help="also store failed episodes")
    p.add_argument("--max-steps", type=int, default=300)
    return p


def parse_args(argv: list[str]) -> CollectConfig:
    from spacedex.sim.config import SPLITS

    a = build_parser().parse_args(argv)
    if a.episodes < 1:
        raise InputError(f"--episodes {a.episodes}: expected a positive integer")
    if a.split not in SPLITS:
        raise InputError(f"--split {a.split!r}: expected one of {list(SPLITS)}")
    if not 0.0 <= a.recovery_fraction <= 1.0:
        raise InputError(f"--recovery-fraction {a.recovery_fraction}: expected a number in [0, 1]")
    if not 16 <= a.image_size <= 2048:
        raise InputError(f"--image-size {a.image_size}: expected 16..2048 pixels")
    if a.workers < 1:
        raise InputError(f"--workers {a.workers}: expected at least 1")
    start, stop = _parse_seeds(a.seeds)
    return CollectConfig(
        Path(a.out), a.episodes, a.split, start, stop, a.recovery_fraction, a.image_size,
        a.workers, a.keep_failures, a.max_steps,
    )  # fmt: skip


def run_episode(env, seed: int, split: str, recovery_fraction: float) -> tuple[dict, dict | None]:
    """One expert attempt. Returns (log record, frames or None when planning failed)."""
    from spacedex.expert.expert import PlanningError, ScriptedExpert
    from spacedex.expert.recovery import RecoveringExpert, choose_perturbation

    kind = choose_perturbation(seed, recovery_fraction)
    expert = RecoveringExpert(kind, rng_seed=seed) if kind else ScriptedExpert()
    obs, info = env.reset(seed=seed, options={"split": split})
    scene = env.unwrapped.world.scene
    meta: dict[str, Any] = {
        "instruction": obs["instruction"],
        "object": scene.target,
        "category": scene.category,
        "layer": int(scene.layer),
        "shelf_variant": scene.shelf_variant,
        "seed": int(seed),
        "success": False,
        "perturbation": None,
        "perturbation_step": None,
    }
    t0 = time.perf_counter()
    try:
        expert.reset(env)
    except PlanningError as e:
        return {**meta, "failure": "no_plan", "steps": 0, "error": str(e)}, None
    frames: dict[str, list] = {k: [] for k in (*FRAME_KEYS, "action", "timestamp")}
    dt = env.unwrapped.cfg.control_dt
    step = 0
    while True:
        action = expert.act(obs)
        for k in FRAME_KEYS:
            frames[k].append(obs[k])
        frames["action"].append(action)
        frames["timestamp"].append(step * dt)
        obs, _r, term, trunc, info = env.step(action)
        step += 1
        if term or trunc:
            break
    if kind is not None:
        meta["perturbation"] = kind
        meta["perturbation_step"] = expert.perturbation.step
        if meta["perturbation_step"] is None:  # ended before the trigger: not a recovery demo
            meta["perturbation"] = None
    meta["success"] = bool(info["is_success"])
    record = {**meta, "failure": info["failure"], "steps": step, "wall_s": time.perf_counter() - t0}
    return record, {k: np.asarray(v) for k, v in frames.items()}


def _attempt(job: tuple[int, str, float, int, int]) -> tuple[dict, dict | None]:
    """Run in a worker process: one env per process, cached."""
    seed, split, frac, image_size, max_steps = job
    env = _ENV_CACHE.get((image_size, max_steps))
    if env is None:
        from spacedex.sim.config import SimConfig
        from spacedex.sim.env import TieredShelfGraspEnv

        cfg = SimConfig(image_size=image_size, render_depth=False, max_steps=max_steps)
        env = _ENV_CACHE[(image_size, max_steps)] = TieredShelfGraspEnv(cfg)
    return run_episode(env, seed, split, frac)


_ENV_CACHE: dict = {}


def collect(cfg: CollectConfig, progress: bool = True) -> dict[str, Any]:
    from tqdm import tqdm

    from spacedex.data import DatasetWriter
    from spacedex.sim.config import SimConfig

    cfg.out.mkdir(parents=True, exist_ok=True)
    log_path = cfg.out / LOG_NAME
    control_hz = SimConfig().control_hz
    with DatasetWriter(cfg.out, cfg.image_size, control_hz) as writer:
        stored = {int(e["seed"]) for e in writer.root.attrs["episodes"][: writer.n_episodes]}
        # The log is appended after the episode is committed: a seed logged but not stored (a
        # kill between the two) was a failure or a dropped half-write; both are not retried.
        log = [r for r in read_jsonl(log_path)]
        done = {int(r["seed"]) for r in log} | stored
        kept = writer.n_episodes
        bar = tqdm(total=cfg.episodes, initial=min(kept, cfg.episodes), disable=not progress,
                   desc="collect", unit="ep")  # fmt: skip
        seeds = _seed_iter(cfg, done)
        pool = None
        if cfg.workers > 1:
            import multiprocessing as mp

            pool = mp.get_context("spawn").Pool(cfg.workers)
        try:
            while kept < cfg.episodes:
                batch = [next(seeds) for _ in range(cfg.workers)]
                jobs = [
                    (s, cfg.split, cfg.recovery_fraction, cfg.image_size, cfg.max_steps)
                    for s in batch
                ]
                results = pool.map(_attempt, jobs) if pool else [_attempt(j) for j in jobs]
                for record, frames in results:
                    if kept >= cfg.episodes:
                        break
                    meta = {k: record[k] for k in ("instruction", "object", "category", "layer",
                            "shelf_variant", "seed", "success", "perturbation", "perturbation_step")}  # fmt: skip
                    if frames is not None and (record["success"] or cfg.keep_failures):
                        writer.add_episode(frames, meta)
                        kept += int(record["success"]) if not cfg.keep_failures else 1
                        bar.update(1)
                    append_jsonl(log_path, {k: v for k, v in record.items()})
        finally:
            if pool is not None:
                pool.close()
                pool.join()
            bar.close()
        n_frames = writer.n_frames
    from spacedex.data.stats import load_stats

    if kept:
        load_stats(cfg.out)
    log = read_jsonl(log_path)
    return {
        "episodes": kept,
        "frames": n_frames,
        "attempts": len(log),
        "successes": sum(bool(r["success"]) for r in log),
    }


def _seed_iter(cfg: CollectConfig, done: set[int]) -> Iterator[int]:
    s = cfg.seed_start
    while cfg.seed_stop is None or s < cfg.seed_stop:
        if s not in done:
            yield s
        s += 1
    raise InputError(
        f"seed range {cfg.seed_start}:{cfg.seed_stop} exhausted before {cfg.episodes} episodes; "
        "widen --seeds"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg = parse_args(argv)
        summary = collect(cfg)
    except SpaceDexError as e:
        print(f"spacedex collect: error: {e}", file=sys.stderr)
        return 2
    print(summary)
    return 0
