"""Training loop (Accelerate): ``spacedex train --preset NAME --data DIR --out DIR``.

Outputs in OUT/:

    config.json              resolved TrainConfig (policy config nested) and the data directory
    provenance.jsonl         code commit, library versions and CPU of each start or resume
    train_log.jsonl          one line per ``log_every`` steps: step, epoch, losses, lr, samples/s
    checkpoints/step_NNNNNNN policy checkpoints (save_pretrained: config.json + model.safetensors)
    latest/                  the newest policy checkpoint (what ``load_policy(OUT)`` loads)
    state/step_NNNNNNN       weights, optimizer, scheduler, EMA, one RNG file per process, as
                             safetensors + JSON, no pickle (spacedex.policy.training_state)
    state/latest.json        which state to resume from, written after the state itself

Re-running the same command after a kill resumes from state/latest.json: same step count, same
learning-rate schedule, same data order. Only max_steps and epochs may change on resume.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Sampler

from spacedex.config import parse_overrides
from spacedex.errors import InputError, SpaceDexError, run_job
from spacedex.io import append_jsonl, atomic_write_json, atomic_write_text, read_jsonl
from spacedex.provenance import log_provenance
from spacedex.run_state import RunSaver
from spacedex.train_config import (
    FAMILY_DEFAULTS,
    RECORDED_ONLY,
    RESUMABLE_CHANGES,
    TrainConfig,
    _check_resume_config,
    build_config,
    resume_differences,
)
from spacedex.training_setup import (
    epoch_geometry,
    is_fsdp,
    make_accelerator,
    resolve_mixed_precision,
)

log = logging.getLogger(__name__)

# Re-exported: these names were defined here before the run's settings moved to train_config,
# and are imported from here.
__all__ = [
    "FAMILY_DEFAULTS", "RECORDED_ONLY", "RESUMABLE_CHANGES", "EpochSampler", "TrainConfig",
    "build_config", "logged_loss", "logged_rate", "main", "resume_differences", "train",
]  # fmt: skip


class EpochSampler(Sampler[int]):
    """A permutation per epoch from (seed, epoch), so a resumed run sees the same order.

    ``skip`` drops the first samples of the permutation once, to resume mid-epoch.
    """

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed, self.epoch, self.skip = n, seed, 0, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        order = torch.randperm(self.n, generator=g).tolist()
        skip, self.skip = self.skip, 0
        return iter(order[skip:])

    def __len__(self) -> int:
        return self.n - self.skip


def _init_weights(policy: torch.nn.Module, init_from: str) -> None:
    """Copy a checkpoint's weights into ``policy``; refuse one of another architecture.

    Tensors of modules the checkpoint lacks (a token this run's config adds, such as the mask
    geometry token) keep their fresh initialisation and are listed; everything else must match.
    """
    from spacedex.policy import load_policy

    path = Path(init_from)
    if not path.exists():
        raise InputError(f"init_from={init_from!r}: no such checkpoint directory")
    source = load_policy(path)
    try:
        result = policy.load_state_dict(source.state_dict(), strict=False)
    except RuntimeError as e:
        first = str(e).strip().splitlines()[:3]
        raise InputError(
            f"init_from={init_from!r} holds another architecture than this run's policy "
            f"({' '.join(first)[:300]}); use a checkpoint of the same preset and sizes"
        ) from e
    if result.unexpected_keys:
        raise InputError(
            f"init_from={init_from!r} holds another architecture than this run's policy: it has "
            f"tensors this policy lacks, {sorted(result.unexpected_keys)[:6]}"
        )
    if result.missing_keys:
        modules = sorted({k.rsplit(".", 2)[0] for k in result.missing_keys})
        log.info("init_from: %d tensors start fresh, in %s", len(result.missing_keys), modules)


def _cache_features(dataset, policy, cfg, accelerator, progress: bool) -> None:
    """Train a frozen backbone's policy on its tokens, encoded once per frame, when they fit."""
    from spacedex.policy.feature_cache import dataset_features, feature_nbytes

    need = feature_nbytes(dataset, cfg.policy)
    if need > cfg.cache_features_gb * 1e9:
        log.warning("backbone features would take %.1f GB > cache_features_gb=%s: encoding the "
                    "images every step", need / 1e9, cfg.cache_features_gb)  # fmt: skip
        return
    with accelerator.main_process_first():  # the main process encodes, the others read
        dataset.set_features(*dataset_features(dataset, policy.obs_encoder.vision, progress))


def train(
    cfg: TrainConfig, data_dir: str | Path, out_dir: str | Path, progress: bool = True
) -> dict:
    """Train (or resume) a policy; returns a summary of the last step.

    The main process claims ``out_dir`` and holds its lock for the whole run, so a second
    ``train`` into it stops with one line instead of interleaving checkpoints."""
    from spacedex.data.reader import DatasetReader
    from spacedex.outputs import output_directory

    DatasetReader(data_dir)  # a missing or damaged dataset is refused before --out is touched
    resolve_mixed_precision(cfg.mixed_precision)  # a launcher conflict, too
    # The launcher's global rank: the Accelerator (which would tell) is not made yet, and a
    # PartialState made this early reports every process as the main one.
    if int(os.environ.get("RANK", "0")) != 0:
        return _train(cfg, data_dir, out_dir, progress)
    with output_directory(out_dir, "train", legacy=("config.json", "train_log.jsonl")):
        return _train(cfg, data_dir, out_dir, progress)


def _train(cfg: TrainConfig, data_dir: str | Path, out_dir: str | Path, progress: bool) -> dict:
    from accelerate.utils import set_seed
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel
    from tqdm.auto import tqdm

    from spacedex.data import SequenceDataset, load_stats
    from spacedex.policy import training_state
    from spacedex.policy.policy import SpaceDexPolicy

    data_dir, out = Path(data_dir), Path(out_dir)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    accelerator = make_accelerator(cfg.mixed_precision, cfg.gradient_accumulation_steps)
    fsdp = is_fsdp(accelerator)
    if fsdp and cfg.ema:
        raise InputError(
            "ema=true is not supported under FSDP (the EMA would hold whole copies of sharded "
            "parameters); train with --set ema=false, or launch with DDP"
        )
    resolved = {
        "train": cfg.to_dict(),
        "data": str(data_dir.resolve()),
        "mixed_precision": accelerator.mixed_precision,
    }
    main_proc = accelerator.is_main_process
    # Under `accelerate launch` every process runs this function; files shared by all of them
    # (run config, statistics, checkpoints, log) are written by the main process only.
    with accelerator.main_process_first():
        _check_resume_config(out, resolved)
        if main_proc:
            out.mkdir(parents=True, exist_ok=True)
            atomic_write_json(out / "config.json", resolved)
            log_provenance(out, processes=accelerator.num_processes)
        stats = load_stats(data_dir, horizon=cfg.policy.horizon)
    set_seed(cfg.seed)  # the same seed on every process: identical initial weights
    dataset = SequenceDataset.from_config(data_dir, cfg.policy)
    if cfg.policy.goal_vector:
        from spacedex.data.goals import episode_goals
        from spacedex.data.stats import goal_stats

        # Every process measures the goals it trains on; the main one first, so that the
        # others read its cache instead of rebuilding the scenes again.
        with accelerator.main_process_first():
            goals = episode_goals(
                dataset.reader,
                dataset.episode_ids,
                dataset.views,
                progress and main_proc,
                shelf=cfg.policy.goal_shelf,
                inputs=cfg.goal_inputs,
            )
        dataset.set_goals(goals)
        stats = {
            **stats,
            **goal_stats(dataset.reader, dataset.episode_ids, goals, cfg.policy.horizon),
        }
    if cfg.mask_inputs == "perceived":
        from spacedex.perception.dataset_masks import perceived_masks

        with accelerator.main_process_first():  # the main process tracks, the others read
            dataset.set_masks(perceived_masks(dataset, progress and main_proc))
    rgb_size = cfg.policy.image_size
    if 0 < dataset.image_nbytes(rgb_size) <= cfg.cache_images_gb * 1e9:
        dataset.cache_images(rgb_size)
    accum = cfg.gradient_accumulation_steps
    # Windows per optimizer step, over every process and micro-batch.
    global_batch = cfg.batch_size * accelerator.num_processes * accum
    drop_last, steps_per_epoch = epoch_geometry(
        len(dataset), cfg.batch_size, accelerator.num_processes, accum
    )
    total = cfg.max_steps or cfg.epochs * steps_per_epoch

    policy = SpaceDexPolicy(cfg.policy)
    pointer = out / "state" / "latest.json"
    if cfg.init_from and not pointer.is_file():
        _init_weights(policy, cfg.init_from)
    policy.set_normalization(stats)
    if cfg.policy.freeze_backbone and cfg.cache_features_gb > 0:
        _cache_features(dataset, policy, cfg, accelerator, progress and main_proc)
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    # The prepared scheduler advances num_processes times per optimizer step (Accelerate's
    # convention for split_batches=False), so its lengths are counted in those units.
    n_proc = accelerator.num_processes
    scheduler = get_cosine_schedule_with_warmup(
        optimizer, cfg.warmup_steps * n_proc, total * n_proc
    )
    sampler = EpochSampler(len(dataset), cfg.seed)
    loader = DataLoader(
        dataset,
        batch_size=cfg.batch_size,
        sampler=sampler,
        drop_last=drop_last,
        num_workers=cfg.num_workers,
        persistent_workers=cfg.num_workers > 0,
        # Its own generator: creating an iterator must not draw from the global RNG, or a
        # resumed run would sample different noise than an uninterrupted one.
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    ema = (
        EMAModel(params, decay=cfg.ema_decay, use_ema_warmup=True, power=0.75) if cfg.ema else None
    )
    policy, optimizer, scheduler, loader = accelerator.prepare(policy, optimizer, scheduler, loader)
    # FSDP replaces the parameters with sharded ones; clipping must see the live ones.
    params = [p for p in policy.parameters() if p.requires_grad]
    if ema is not None:
        ema.to(accelerator.device)
    if accelerator.num_processes > 1:
        # Different diffusion noise / timesteps / camera dropout on each process.
        set_seed(cfg.seed + accelerator.process_index)

    saver = RunSaver(accelerator, policy, optimizer, scheduler, ema, params, cfg.policy, out,
                     cfg.keep_checkpoints, fsdp)  # fmt: skip
    step = 0
    if pointer.is_file():
        step, name = training_state.read_pointer(pointer)
        advice = (
            f"delete {out / 'state'} to restart this run from step 0, or train into a new --out "
            f"with --set init_from={out / 'latest'} to start from its weights"
        )
        saver.load(name, advice)
    # Drop log lines of steps whose state was lost with a kill (all of them when the kill came
    # before the first state was saved), so the log never repeats a step.
    log_path = out / "train_log.jsonl"
    if main_proc and log_path.exists():
        kept = [r for r in read_jsonl(log_path) if r.get("step", 0) <= step]
        atomic_write_text(log_path, "".join(json.dumps(r) + "\n" for r in kept))
    accelerator.wait_for_everyone()

    save = saver.save

    bar = tqdm(
        total=total, initial=step, disable=not (progress and main_proc), desc="train", unit="step"
    )
    last: dict[str, float] = {}
    policy.train()
    t0, seen = time.perf_counter(), 0
    try:
        while step < total:
            epoch, offset = divmod(step, steps_per_epoch)
            loader.set_epoch(epoch)
            sampler.skip = offset * global_batch
            sums: dict[str, float] = {}
            for batch in loader:
                # Accelerate scales the loss by 1/accum and skips the optimizer, scheduler
                # and zero_grad (and DDP's gradient sync) until the step's last micro-batch.
                with accelerator.accumulate(policy):
                    losses = policy(batch)
                    accelerator.backward(losses["loss"])
                    grad_norm = None
                    if accelerator.sync_gradients and cfg.grad_clip > 0:
                        grad_norm = accelerator.clip_grad_norm_(params, cfg.grad_clip)
                    optimizer.step()
                    scheduler.step()
                    optimizer.zero_grad(set_to_none=True)
                seen += batch["action"].shape[0] * accelerator.num_processes
                for k, v in losses.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
                if not accelerator.sync_gradients:
                    continue
                if ema is not None:
                    ema.step(params)
                step += 1
                # The step's losses: the mean over its micro-batches (the loss of the batch).
                last = {k: v / accum for k, v in sums.items()}
                sums = {}
                if grad_norm is not None:
                    full = getattr(grad_norm, "full_tensor", None)  # a DTensor under FSDP
                    last["grad_norm"] = float(full() if full else grad_norm)
                bar.update(1)
                bar.set_postfix(loss=f"{last['loss']:.4f}")
                if step % cfg.log_every == 0 or step == total:
                    rate = seen / max(time.perf_counter() - t0, 1e-9)
                    rec = {
                        "step": step,
                        "epoch": epoch,
                        **last,
                        "lr": scheduler.get_last_lr()[0],
                        "samples_per_s": rate,
                    }
                    if not math.isfinite(last["loss"]):
                        raise SpaceDexError(f"loss became {last['loss']} at step {step}")
                    if main_proc:
                        append_jsonl(out / "train_log.jsonl", rec)
                    t0, seen = time.perf_counter(), 0
                if step % cfg.checkpoint_every == 0 or step == total:
                    save(step)
                # An epoch is steps_per_epoch steps on every process, whatever the sharded
                # loader yields (with several processes it may pad an uneven last batch round).
                if step >= total or step % steps_per_epoch == 0:
                    break
    except KeyboardInterrupt:
        bar.close()
        save(step)  # an interrupt keeps everything up to now
        raise
    bar.close()
    return {"step": step, "total_steps": total, **last}


def logged_rate(out: str | Path) -> float | None:
    """Median samples/s of a run's ``train_log.jsonl`` (each line covers ``log_every`` steps,
    across every sitting of a resumed run); None without a log."""
    rates = [
        r["samples_per_s"]
        for r in read_jsonl(Path(out) / "train_log.jsonl")
        if "samples_per_s" in r
    ]
    return float(statistics.median(rates)) if rates else None


def logged_loss(out: str | Path, last: int = 5) -> float | None:
    """Mean diffusion loss (``loss_main``) over the last ``last`` lines of a run's
    ``train_log.jsonl``; None without a log. One line is one batch, too noisy alone, and the
    total ``loss`` adds the arm/hand auxiliary terms only where the model separates them, so it
    does not compare across the ablations."""
    losses = [r["loss_main"] for r in read_jsonl(Path(out) / "train_log.jsonl") if "loss_main" in r]
    return float(statistics.fmean(losses[-last:])) if losses else None


def main(argv: list[str] | None = None) -> int:
    """``spacedex train --preset NAME --data DIR --out DIR [--max-steps N] [--set k=v ...]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["train"]:
        argv = argv[1:]
    parser = argparse.ArgumentParser(
        prog="spacedex train", description="Train the low-level controller on a demo dataset."
    )
    parser.add_argument("--preset", default="cpu", help="policy preset (default: cpu)")
    parser.add_argument("--data", required=True, help="dataset directory (holds dataset.zarr)")
    parser.add_argument("--out", required=True, help="output directory; re-run to resume")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after N steps")
    parser.add_argument(
        "--set",
        dest="overrides",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="config overrides, e.g. lr=3e-4 policy.d_model=128 (see docs/policy.md)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = parser.parse_args(argv)

    def work() -> dict:
        cfg = build_config(args.preset, parse_overrides(args.overrides), args.max_steps)
        return train(cfg, args.data, args.out, progress=not args.no_progress)

    rc, summary = run_job("spacedex train", work, "state saved, re-run the command to resume")
    if rc:
        return rc
    if int(os.environ.get("RANK", "0")) == 0:  # one summary line under `accelerate launch`
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
