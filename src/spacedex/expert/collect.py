"""``spacedex collect``: run the scripted side-grasp expert over scene seeds into a dataset.

``--episodes N`` is the number of episodes to *store*. Without ``--keep-failures`` only
successful expert episodes are stored, so N is the number of training demonstrations; with it,
failed episodes are stored too, flagged ``success: false`` (``SequenceDataset`` leaves them out
of training unless ``include_failures``), and N counts them.

About ``--recovery-fraction`` of the seeds (deterministic per seed) carry one perturbation
(``spacedex.expert.recovery``); its type and control step go into the episode record.

``--action-noise SIGMA`` (rad, default 0) adds smooth seeded noise to the arm joint targets that
are *executed*, while the expert's own targets are *stored* (DART, Laskey et al. 2017). A cloned
controller drifts off the expert's path; these demos show the expert's answer from beside it.

``--cleared-fraction F`` (default 0): about F of the seeds (deterministic per seed) whose target
is blocked are demonstrated as the target's grasp after the removal, starting where the agent
leaves a scene once its blockers are placed aside (``start_first_subtask(cleared=True)``),
instead of as the first blocker's removal. Their records carry ``cleared: true``, so unlike the
settings above it may change between runs on one directory: a dataset can be extended with
cleared demos.

``--removed-fraction F`` (default 0): about F of the other blocked seeds (deterministic per seed)
are demonstrated as the target's grasp after the expert removed the blockers for real
(:func:`remove_for_real`): the target stands where those grasps left it, pushed or knocked over
at times, as a learned controller's removal leaves it and a cleared demo never shows. Their
records carry ``removed: true``, how far the target had moved and tipped, and the goal vectors
of their first frame (which, unlike a cleared demo's, cannot be rebuilt from the seed). Like
``--cleared-fraction`` it may change between runs on one directory. ``--removed-from-seed S``
applies it to seeds S and above only, so one run stores what a plain run that stopped before
seed S and was then resumed with ``--removed-fraction`` stores (the shipped checkpoint's demos).

Every attempt, stored or not, is logged to ``DIR/collection_log.jsonl``. Episodes are committed
one at a time, in seed order, through ``spacedex.data.DatasetWriter`` (a killed run keeps every
complete episode). Re-running with the same arguments resumes: logged or stored seeds are not
attempted again, and because attempts run in seed order and each is deterministic, a collection
interrupted and resumed stores the same episodes as one that ran straight through. The settings
that change what an episode holds are kept in ``DIR/collect_config.json``; a resume with other
values is refused. Each start or resume appends the code commit, library versions and CPU to
``DIR/provenance.jsonl``. The run ends by printing one JSON line (counts, success rates by category
and layer, wall time).
"""

from __future__ import annotations

import collections
import json
import sys
import time
from collections.abc import Iterator
from typing import Any

from spacedex.data.first_frame import start_first_subtask
from spacedex.errors import run_job
from spacedex.expert.collect_args import (
    CONFIG_NAME,
    EXPERT_NAME,
    RESUME_DEFAULTS,
    RESUME_KEYS,
    SIM_FIELDS_OWNED,
    CollectConfig,
    _parse_seeds,
    build_parser,
    check_demo_mix,
    demo_overrides,
    expert_config,
    parse_args,
    parse_sim_set,
    read_settings,
    sim_config,
)
from spacedex.expert.collect_episode import choose_cleared, choose_removed, make_expert, run_episode
from spacedex.expert.real_removal import remove_for_real
from spacedex.expert.rollout import FRAME_KEYS, NOISE_CORRELATION, ArmNoise, ExpertRun, roll_expert
from spacedex.io import append_jsonl, pin_settings, read_jsonl
from spacedex.provenance import log_provenance
from spacedex.workers import spawn_pool

# Re-exported: these names were defined here before collection was split into modules
# (collect_args, collect_episode, real_removal, rollout), and are imported from here.
__all__ = [
    "CONFIG_NAME", "EXPERT_NAME", "FRAME_KEYS", "LOG_NAME", "META_KEYS", "NOISE_CORRELATION",
    "REMOVED_META_KEYS", "RESUME_DEFAULTS", "RESUME_KEYS", "SIM_FIELDS_OWNED", "ArmNoise",
    "CollectConfig", "ExpertRun", "_parse_seeds", "build_parser", "check_demo_mix",
    "choose_cleared", "choose_removed", "collect", "demo_overrides", "expert_config", "main",
    "make_expert", "parse_args", "parse_sim_set", "read_settings", "remove_for_real",
    "roll_expert", "run_episode", "sim_config", "start_first_subtask", "summarize",
]  # fmt: skip

LOG_NAME = "collection_log.jsonl"
META_KEYS = (
    "instruction", "object", "category", "layer", "shelf_variant", "seed", "success",
    "perturbation", "perturbation_step", "split", "failure", "steps", "cleared", "removed",
)  # fmt: skip
# Stored with an episode when its record has them (demos after a real removal).
REMOVED_META_KEYS = ("target_moved_m", "target_tipped_deg", "removal_steps", "goal_vectors")


_ENV_CACHE: dict = {}


def _env(resolution: int, max_steps: int, overrides: dict[str, Any] | None = None):
    """One env per process, kept between attempts (building the renderer is slow). Its images
    are rendered only for the frames a demo keeps (lazy_images)."""
    overrides = overrides or {}
    key = (resolution, max_steps, json.dumps(overrides, sort_keys=True))
    env = _ENV_CACHE.get(key)
    if env is None:
        from spacedex.sim.env import TieredShelfGraspEnv

        cfg = sim_config(resolution, max_steps, overrides)
        # subtask_success: a demo of a blocker's grasp ends, a success, once the blocker is held.
        env = _ENV_CACHE[key] = TieredShelfGraspEnv(cfg, lazy_images=True, subtask_success=True)
    return env


def _attempt(
    job: tuple[int, str, float, int, int, float, float, float, dict, float, dict],
) -> tuple[dict, dict | None]:
    seed, split, frac, resolution, max_steps, noise, cleared, rise, overrides, removed, sim = job
    from spacedex.ray_backend import placement

    env = _env(resolution, max_steps, sim)
    record, frames = run_episode(
        env, seed, split, frac, action_noise=noise, cleared_fraction=cleared, entry_rise=rise,
        expert_overrides=overrides, removed_fraction=removed,
    )  # fmt: skip
    return {**record, "ran_on": placement()}, frames  # the log says where each attempt ran


# -- the collection loop ----------------------------------------------------------------------
def _seed_iter(cfg: CollectConfig, done: set[int]) -> Iterator[int]:
    s = cfg.seed_start
    while cfg.seed_stop is None or s < cfg.seed_stop:
        if s not in done:
            yield s
        s += 1


def collect(cfg: CollectConfig, progress: bool = True) -> dict[str, Any]:
    """Collect until ``cfg.episodes`` are stored (or the seed range runs out); the summary."""
    from spacedex.outputs import output_directory

    with output_directory(cfg.out, "collect", legacy=(CONFIG_NAME, LOG_NAME, "dataset.zarr")):
        return _collect(cfg, progress)


def _collect(cfg: CollectConfig, progress: bool) -> dict[str, Any]:
    from tqdm import tqdm

    from spacedex.data import DatasetWriter
    from spacedex.sim.config import SimConfig

    t_start = time.perf_counter()
    log_path = cfg.out / LOG_NAME
    control_hz = SimConfig().control_hz
    with DatasetWriter(cfg.out, cfg.resolution, control_hz) as writer:
        pin_settings(cfg.out / CONFIG_NAME, cfg.settings(), RESUME_KEYS, RESUME_DEFAULTS)
        log_provenance(cfg.out, workers=cfg.workers, backend=cfg.backend)
        stored = writer.root.attrs["episodes"][: writer.n_episodes]
        logged = {int(r["seed"]) for r in read_jsonl(log_path)}
        # The log line follows the commit: a kill between the two leaves a stored, unlogged
        # seed. Log it from its record so attempts stay counted.
        for meta in stored:
            if int(meta["seed"]) not in logged:
                append_jsonl(log_path, {**meta, "stored": True, "reconstructed": True})
        done = logged | {int(m["seed"]) for m in stored}
        kept = writer.n_episodes
        attempts_now = successes_now = 0
        bar = tqdm(total=cfg.episodes, initial=min(kept, cfg.episodes), disable=not progress,
                   desc="collect", unit="ep", dynamic_ncols=True)  # fmt: skip
        seeds = _seed_iter(cfg, done)
        pool, slots = None, cfg.workers
        if cfg.backend == "ray":  # the same loop, its attempts run as Ray tasks
            from spacedex.ray_backend import TaskPool, start

            start(cfg.address, cfg.workers or None)
            pool = TaskPool(cfg.workers or None)
            slots = pool.slots
        elif cfg.workers > 1:
            pool = spawn_pool(cfg.workers)
        pending: collections.deque = collections.deque()
        exhausted = False
        try:

            def submit() -> bool:
                seed = next(seeds, None)
                if seed is None:
                    return False
                job = (seed, cfg.split, cfg.recovery_fraction, cfg.resolution, cfg.max_steps,
                       cfg.action_noise, cfg.cleared_fraction, cfg.entry_rise,
                       cfg.expert_overrides, cfg.removed_share(seed), cfg.sim_overrides)  # fmt: skip
                pending.append(pool.apply_async(_attempt, (job,)) if pool else job)
                return True

            while kept < cfg.episodes:
                # Keep every worker busy; results are committed strictly in seed order.
                while len(pending) < slots and submit():
                    pass
                if not pending:
                    exhausted = True
                    break
                head = pending.popleft()
                record, frames = head.get() if pool else _attempt(head)
                attempts_now += 1
                store = frames is not None and (record["success"] or cfg.keep_failures)
                if store:
                    meta = {k: record[k] for k in (*META_KEYS, *REMOVED_META_KEYS) if k in record}
                    writer.add_episode(frames, meta)
                    kept += 1
                append_jsonl(log_path, {**record, "stored": store})
                successes_now += int(record["success"])
                bar.set_postfix(attempts=attempts_now, successes=successes_now, refresh=False)
                bar.update(int(store))
        finally:
            if pool is not None:
                pool.terminate()  # results still in flight are not logged: re-run on resume
                pool.join()
            bar.close()
        n_frames = writer.n_frames
        episodes = list(writer.root.attrs["episodes"][: writer.n_episodes])
    if kept:
        from spacedex.data.stats import load_stats

        load_stats(cfg.out)
    return summarize(cfg, read_jsonl(log_path), episodes, n_frames, time.perf_counter() - t_start,
                     attempts_now, complete=not exhausted)  # fmt: skip


def _rates(records: list[dict], key: str) -> dict[str, dict[str, Any]]:
    groups: dict[str, list[bool]] = collections.defaultdict(list)
    for r in records:
        groups[str(r[key])].append(bool(r["success"]))
    return {
        k: {"attempts": len(v), "successes": sum(v), "rate": round(sum(v) / len(v), 4)}
        for k, v in sorted(groups.items())
    }


def summarize(
    cfg: CollectConfig,
    log: list[dict],
    episodes: list[dict],
    n_frames: int,
    wall_s: float,
    attempts_now: int,
    complete: bool = True,
) -> dict[str, Any]:
    successes = sum(bool(r["success"]) for r in log)
    return {
        "out": str(cfg.out),
        "complete": complete,
        "episodes_written": len(episodes),
        "training_episodes": sum(bool(m["success"]) for m in episodes),
        "failed_episodes_stored": sum(not m["success"] for m in episodes),
        "recovery_episodes": sum(m.get("perturbation") is not None for m in episodes),
        "cleared_episodes": sum(bool(m.get("cleared")) for m in episodes),
        "removed_episodes": sum(bool(m.get("removed")) for m in episodes),
        "frames": n_frames,
        "attempts": len(log),
        "attempts_this_run": attempts_now,
        "successes": successes,
        "success_rate": round(successes / len(log), 4) if log else None,
        "by_category": _rates(log, "category"),
        "by_layer": _rates(log, "layer"),
        "failures": dict(collections.Counter(r.get("failure") for r in log if not r["success"])),
        "resolution": cfg.resolution,
        "action_noise": cfg.action_noise,
        "entry_rise": cfg.entry_rise,
        "cleared_fraction": cfg.cleared_fraction,
        "removed_fraction": cfg.removed_fraction,
        "removed_from_seed": cfg.removed_from_seed,
        "workers": cfg.workers,
        "wall_s": round(wall_s, 2),
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)

    def work() -> tuple[CollectConfig, dict[str, Any]]:
        cfg, progress = parse_args(argv)
        return cfg, collect(cfg, progress=progress)

    rc, result = run_job("spacedex collect", work)
    if rc:
        return rc
    cfg, summary = result
    print(json.dumps(summary))
    if not summary["complete"]:
        print(
            f"spacedex collect: seed range {cfg.seed_start}:{cfg.seed_stop} ran out after "
            f"{summary['episodes_written']} of {cfg.episodes} episodes; widen --seeds",
            file=sys.stderr,
        )
        return 1
    return 0
