"""``spacedex dagger``: the expert takes over from states a trained policy drove into.

For each scene seed the policy runs alone, as in a demo (the scene's first sub-task, the
ground-truth goal mask on one head view, its receding horizon), until its episode ends. If it
failed at step T, the scene is restored (``env.snapshot``) to the state ``back`` steps before
T, for each ``--back``, and the scripted expert re-plans and finishes from there. Each takeover
the expert completes is stored as an episode that starts at the restored state, labelled with
the expert's commands: the correction from a state the policy reached itself.

This is DAgger's data aggregation with takeovers instead of per-state labels, because the
expert is a script with phases whose command depends on its plan, not a function of the state
alone. Training on the grown dataset (``spacedex train --set init_from=CKPT``) closes the loop.

``--base DIR`` first copies an existing dataset (the demos) into ``--out``, so that ``--out`` is
the aggregate to train on; the simulator takes the base's ``sim_overrides`` (its
``collect_config.json``, e.g. a painted shelf) and the expert the base's ``entry_rise`` and
``expert_overrides``, so that the takeovers look and move like the demos; ``--sim-set`` adds to
the simulator's. Every seed is logged to ``DIR/dagger_log.jsonl`` after its episodes
are committed; a re-run with the same arguments skips logged seeds. The settings that change
what is stored are kept in ``DIR/dagger_config.json``; a resume with other values is refused.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.agent import takes_seed
from spacedex.data.goals import GOALS_NAME
from spacedex.data.schema import largest_mask_view
from spacedex.errors import InputError, run_json_job
from spacedex.expert.collect import (
    _env,
    _parse_seeds,
    parse_sim_set,
    roll_expert,
    start_first_subtask,
)
from spacedex.expert.collect_args import expert_config
from spacedex.expert.collect_args import read_settings as read_collect_settings
from spacedex.io import append_jsonl, atomic_write_bytes, pin_settings, read_jsonl
from spacedex.workers import check_workers, spawn_pool

LOG_NAME = "dagger_log.jsonl"
CONFIG_NAME = "dagger_config.json"
ZARR_NAME = "dataset.zarr"


@dataclasses.dataclass(frozen=True)
class DaggerConfig:
    policy: str  # checkpoint directory
    out: Path
    seed_start: int
    seed_stop: int
    base: Path | None = None
    split: str = "train"
    backs: tuple[int, ...] = (8, 24)  # takeovers this many steps before the policy's failure
    resolution: int = 128
    policy_steps: int = 300  # the policy's step budget
    expert_steps: int = 300  # each takeover's step budget
    workers: int = 1
    keep_failures: bool = False
    sim_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)  # SimConfig
    # The base demos' expert (collect_config.json): takeovers are labelled the way they were.
    entry_rise: float = 0.0
    expert_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)  # SideGraspConfig

    def settings(self) -> dict[str, Any]:
        """What a resume must match: everything that changes a stored episode."""
        return {
            "policy": str(Path(self.policy).resolve()),
            "split": self.split,
            "backs": list(self.backs),
            "resolution": self.resolution,
            "policy_steps": self.policy_steps,
            "expert_steps": self.expert_steps,
            "keep_failures": self.keep_failures,
            "sim_overrides": dict(self.sim_overrides),
            "entry_rise": self.entry_rise,
            "expert_overrides": dict(self.expert_overrides),
        }


# -- one seed -------------------------------------------------------------------------------
def rollout(env, policy, seed: int, split: str, max_steps: int) -> tuple[dict, list]:
    """Run ``policy`` from the reset of ``seed``: (record, the snapshot before each step).

    The record holds the outcome, the step count and the head ``view`` the policy ran on."""
    obs = start_first_subtask(env, seed, split)
    u = env.unwrapped
    if callable(getattr(policy, "reset", None)):
        policy.reset(env)  # a privileged policy reads its goal here (spacedex.policy.state)
    seeded = takes_seed(policy)
    view = largest_mask_view(obs["head_mask"])  # the dataset's view rule
    goal = None
    if getattr(policy.cfg, "goal_vector", False):  # measured at the start, as for training
        from spacedex.data.goals import measure_goal

        size, mask = obs["head_mask"].shape[-1], obs["head_mask"][view]
        goal = measure_goal(env, view, size, mask, shelf=getattr(policy.cfg, "goal_shelf", False))
    n_exec, n_obs = int(policy.cfg.n_action_steps), int(policy.cfg.n_obs_steps)
    history: collections.deque = collections.deque(maxlen=n_obs)
    snaps: list = []
    info: dict[str, Any] = {"is_success": False, "failure": "timeout"}
    ended = False
    while not ended and len(snaps) < max_steps:
        history.append({k: np.asarray(obs[k]) for k in ("head_rgb", "head_mask", "wrist_rgb")}
                       | {k: np.asarray(obs[k], np.float32) for k in ("tactile", "proprio")})  # fmt: skip
        frames = [history[0]] * (n_obs - len(history)) + list(history)
        pobs = {k: np.stack([f[k] for f in frames]) for k in frames[0]} if n_obs > 1 else frames[0]
        pobs = {**pobs, "view": view, "instruction": obs["instruction"]}
        if goal is not None:
            pobs["goal"] = np.tile(goal, (n_obs, 1)) if n_obs > 1 else goal
        if seeded:
            chunk = policy.predict_chunk(pobs, seed=(seed * 7919 + len(snaps)) % (2**31 - 1))
        else:
            chunk = policy.predict_chunk(pobs)
        for action in chunk[:n_exec]:
            snaps.append(u.snapshot())
            obs, _r, term, trunc, info = env.step(action)
            ended = term or trunc
            if ended or len(snaps) >= max_steps:
                break
    record = {
        "seed": int(seed),
        "policy_success": bool(info["is_success"]),
        "policy_failure": None if info["is_success"] else info["failure"] or "timeout",
        "policy_steps": len(snaps),
        "view": view,
        "instruction": obs["instruction"],
    }
    return record, snaps


def takeover(env, snap, max_steps: int, expert_cfg=None) -> tuple[dict, dict | None]:
    """Restore ``snap`` and let the expert (``SideGraspConfig``, default if None) finish:
    (outcome, frames from the restored state)."""
    from spacedex.expert.side_grasp import SideGrasp

    obs = env.unwrapped.restore(snap)
    expert = SideGrasp(expert_cfg)
    # The script ran out without a success (phase done): it stays so, the frames end there.
    run = roll_expert(env, expert, obs, max_steps=max_steps, stop_when_done=True)
    if run.error is not None:  # the script found no plan from here: a failed takeover
        return {"success": False, "failure": "expert_error", "steps": run.steps, "error": run.error}, None  # fmt: skip
    success = bool(run.info["is_success"])
    outcome = {
        "success": success,
        "failure": None if success else run.info["failure"] or "timeout",
        "steps": run.steps,
        "phase": expert.phase,
    }
    return outcome, run.frames


def relabel_seed(env, policy, cfg: DaggerConfig, seed: int) -> tuple[dict, list]:
    """The policy's rollout of ``seed`` and its takeovers: (log record, [(meta, frames)])."""
    t0 = time.perf_counter()
    record, snaps = rollout(env, policy, seed, cfg.split, cfg.policy_steps)
    scene = env.unwrapped.world.scene
    goal = scene.objects[env.unwrapped.goal_index]
    base_meta = {
        "instruction": record.pop("instruction"),
        "object": goal.name,
        "category": goal.category,
        "layer": int(goal.layer),
        "shelf_variant": scene.shelf_variant,
        "seed": int(seed),
        "split": cfg.split,
        "perturbation": None,
        "perturbation_step": None,
        "view": record["view"],
    }
    record.update(category=goal.category, layer=int(goal.layer), takeovers=[])
    episodes = []
    if not record["policy_success"]:
        starts = sorted({max(0, len(snaps) - b) for b in cfg.backs})
        expert_cfg = expert_config(cfg.entry_rise, cfg.expert_overrides)
        for start in starts:
            outcome, frames = takeover(env, snaps[start], cfg.expert_steps, expert_cfg)
            kept = outcome["success"] or cfg.keep_failures
            store = frames is not None and outcome["steps"] > 0 and kept
            record["takeovers"].append({"step": start, **outcome, "stored": store})
            if store:
                meta = {**base_meta, "success": outcome["success"], "failure": outcome["failure"],
                        "steps": outcome["steps"]}  # fmt: skip
                meta["takeover"] = {"step": start, "policy_failure": record["policy_failure"],
                                    "policy_steps": record["policy_steps"]}  # fmt: skip
                episodes.append((meta, frames))
    record["wall_s"] = round(time.perf_counter() - t0, 3)
    return record, episodes


_POLICY_CACHE: dict = {}


def _job(job: tuple[DaggerConfig, int]) -> tuple[dict, list]:
    """One seed in a worker process: its env and policy are built once and kept."""
    cfg, seed = job
    policy = _POLICY_CACHE.get(cfg.policy)
    if policy is None:
        import torch

        from spacedex.evaluation.policies import load_eval_policy

        torch.set_num_threads(1)  # one thread per worker: the workers share the cores
        policy = _POLICY_CACHE[cfg.policy] = load_eval_policy(cfg.policy).eval()
    env = _env(cfg.resolution, cfg.policy_steps + cfg.expert_steps, cfg.sim_overrides)
    try:
        return relabel_seed(env, policy, cfg, seed)
    except Exception as e:  # a crash in one seed is logged, not fatal to the run
        err = "".join(traceback.format_exception_only(type(e), e)).strip()
        return {"seed": seed, "error": err, "takeovers": []}, []


# -- the run ----------------------------------------------------------------------------------
def _prepare(cfg: DaggerConfig) -> None:
    """Copy the base dataset in (once, atomically) and pin the settings."""
    if cfg.base is not None and not (cfg.out / ZARR_NAME).exists():
        src = cfg.base / ZARR_NAME
        if not src.is_dir():
            raise InputError(f"--base {cfg.base}: no {ZARR_NAME} there")
        tmp = cfg.out / (ZARR_NAME + ".copying")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp)
        tmp.rename(cfg.out / ZARR_NAME)
        # The demos' measured goal vectors stay valid: they come first, with their indices.
        goals = cfg.base / GOALS_NAME
        if goals.is_file():
            atomic_write_bytes(cfg.out / GOALS_NAME, goals.read_bytes())
    defaults = {"sim_overrides": {}, "entry_rise": 0.0, "expert_overrides": {}}
    pin_settings(cfg.out / CONFIG_NAME, cfg.settings(), defaults=defaults)


def run(cfg: DaggerConfig, progress: bool = True) -> dict[str, Any]:
    """Relabel every seed of the range (resuming); the summary."""
    from spacedex.outputs import output_directory

    with output_directory(cfg.out, "dagger", legacy=(ZARR_NAME, CONFIG_NAME, LOG_NAME)):
        return _run(cfg, progress)


def _run(cfg: DaggerConfig, progress: bool) -> dict[str, Any]:
    from tqdm import tqdm

    from spacedex.data import DatasetWriter
    from spacedex.data.stats import load_stats
    from spacedex.evaluation.policies import checkpoint_dir
    from spacedex.sim.config import SimConfig

    t_start = time.perf_counter()
    checkpoint_dir(cfg.policy)  # a clear error before any work
    _prepare(cfg)
    log_path = cfg.out / LOG_NAME
    done = {int(r["seed"]) for r in read_jsonl(log_path)}
    todo = [s for s in range(cfg.seed_start, cfg.seed_stop) if s not in done]
    stored_now = 0
    with DatasetWriter(cfg.out, cfg.resolution, SimConfig().control_hz) as writer:
        # Episodes committed before a kill whose seed was not yet logged: do not store twice.
        stored_seeds = {int(m["seed"]) for m in writer.root.attrs["episodes"][: writer.n_episodes]
                        if "takeover" in m}  # fmt: skip
        todo = [s for s in todo if s not in stored_seeds]
        bar = tqdm(total=len(todo), disable=not progress, desc="dagger", unit="seed",
                   dynamic_ncols=True)  # fmt: skip
        jobs = [(cfg, s) for s in todo]
        pool = None
        if cfg.workers > 1:
            pool = spawn_pool(cfg.workers)
        try:
            results = pool.imap(_job, jobs) if pool else map(_job, jobs)
            for record, episodes in results:  # in seed order
                for meta, frames in episodes:
                    writer.add_episode(frames, meta)
                stored_now += len(episodes)
                append_jsonl(log_path, record)
                bar.set_postfix(stored=stored_now, refresh=False)
                bar.update()
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
            bar.close()
        n_frames, n_episodes = writer.n_frames, writer.n_episodes
    if n_episodes:
        load_stats(cfg.out)
    return summarize(read_jsonl(log_path), n_episodes, n_frames, stored_now,
                     time.perf_counter() - t_start)  # fmt: skip


def summarize(log: list[dict], n_episodes: int, n_frames: int, stored_now: int, wall_s: float):
    ran = [r for r in log if "error" not in r]
    takeovers = [t for r in ran for t in r["takeovers"]]
    return {
        "seeds": len(log),
        "seed_errors": len(log) - len(ran),
        "policy_successes": sum(r["policy_success"] for r in ran),
        "policy_failures": dict(
            collections.Counter(r["policy_failure"] for r in ran if not r["policy_success"])
        ),  # fmt: skip
        "takeovers": len(takeovers),
        "takeover_successes": sum(t["success"] for t in takeovers),
        "takeover_failures": dict(
            collections.Counter(t["failure"] for t in takeovers if not t["success"])
        ),  # fmt: skip
        "stored_this_run": stored_now,
        "dataset_episodes": n_episodes,
        "dataset_frames": n_frames,
        "wall_s": round(wall_s, 2),
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spacedex dagger", description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="checkpoint directory (or a training run)")
    p.add_argument("--out", required=True, help="dataset directory (created; resumed if present)")
    p.add_argument("--seeds", required=True, help="scene seed range A:B (B exclusive)")
    p.add_argument("--base", help="dataset directory to copy into --out first (the demos)")
    p.add_argument("--split", default="train", help="object split: train or unseen")
    p.add_argument("--back", default="8,24",
                   help="comma-separated steps before the policy's failure to take over at")  # fmt: skip
    p.add_argument("--resolution", "--image-size", dest="resolution", type=int, default=128)
    p.add_argument("--policy-steps", type=int, default=300, help="the policy's step budget")
    p.add_argument("--expert-steps", type=int, default=300, help="each takeover's step budget")
    p.add_argument("--workers", type=int, default=1, help="parallel simulation processes")
    p.add_argument("--keep-failures", action="store_true", help="also store failed takeovers")
    p.add_argument("--sim-set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="SimConfig field of the simulator, over the --base dataset's own")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def parse_args(argv: list[str]) -> tuple[DaggerConfig, bool]:
    from spacedex.sim.config import SPLITS

    try:
        a = build_parser().parse_args(argv)
    except SystemExit as e:
        if e.code == 0:
            raise
        raise InputError("invalid arguments (see usage above)") from None
    start, stop = _parse_seeds(a.seeds)
    if stop is None:
        raise InputError(f"--seeds {a.seeds!r}: expected a closed range A:B")
    try:
        backs = tuple(int(b) for b in a.back.split(","))
    except ValueError:
        raise InputError(
            f"--back {a.back!r}: expected comma-separated integers, e.g. 8,24"
        ) from None
    if not backs or min(backs) < 1:
        raise InputError(f"--back {a.back!r}: expected step counts >= 1")
    if a.split not in SPLITS:
        raise InputError(f"--split {a.split!r}: expected one of {list(SPLITS)}")
    check_workers(a.workers)
    for name in ("policy_steps", "expert_steps"):
        if getattr(a, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} {getattr(a, name)}: expected >= 1")
    if not 16 <= a.resolution <= 2048:
        raise InputError(f"--resolution {a.resolution}: expected 16..2048 pixels")
    base = Path(a.base) if a.base else None
    settings = base_settings(base)
    sim = {**settings.get("sim_overrides", {}), **parse_sim_set(a.sim_set, job="dagger")}
    cfg = DaggerConfig(
        a.policy, Path(a.out), start, stop, base, a.split, backs, a.resolution,
        a.policy_steps, a.expert_steps, a.workers, a.keep_failures, sim,
        float(settings.get("entry_rise", 0.0)), dict(settings.get("expert_overrides", {})),
    )  # fmt: skip
    expert_config(cfg.entry_rise, cfg.expert_overrides)  # a bad base setting is named here
    return cfg, not a.no_progress


def base_settings(base: Path | None) -> dict[str, Any]:
    """The collection settings of the base dataset ({} without a base); a key a dataset from
    before it was recorded lacks is absent, and the default applies."""
    if base is None:
        return {}
    try:
        return dict(read_collect_settings(base))
    except InputError as e:
        raise InputError(f"--base {base}: {e}") from e


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)

    def work() -> dict[str, Any]:
        cfg, progress = parse_args(argv)
        return run(cfg, progress=progress)

    return run_json_job("spacedex dagger", work)


if __name__ == "__main__":
    sys.exit(main())
