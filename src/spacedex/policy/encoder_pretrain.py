"""Self-supervised pretraining of the policy's vision backbone on the project's own renders.

No DINOv2 weights can be fetched here, so the backbone the policy loads (a transformers
``Dinov2Model``) is pretrained the way SimMIM does it: a share of each image's patches is
replaced by the model's own ``mask_token`` (``bool_masked_pos``, which ``Dinov2Model`` takes
for exactly this), and a linear head predicts the masked patches' pixels, each patch
normalised to zero mean and unit variance, from their output tokens (mean squared error over
the masked patches only). The images are a dataset's head views and wrist view, training-split
scenes only, at the policy's input size and normalisation (``vision.resize_images``).

    spacedex pretrain-encoder --data DIR --out OUT [--preset cpu] [--steps 3000] [--set image_size=112 ...]
    spacedex train --preset cpu --data DIR --out RUN --set policy.backbone=OUT/model [policy.freeze_backbone=true]

Layout of ``OUT``: ``pretrain_config.json`` (a resume with other values is refused),
``state/`` (weights and AdamW moments, resumed after a kill), ``log.jsonl`` (train loss and
the loss on held-out episodes' images), ``model/`` (``Dinov2Model.save_pretrained``: config.json,
model.safetensors, and a model card README.md), ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from spacedex.config import Config, check, check_range
from spacedex.errors import InputError
from spacedex.io import append_jsonl, atomic_write_json, atomic_write_text, pin_settings
from spacedex.policy.config import PolicyConfig, cpu_config
from spacedex.policy.vision import build_backbone, resize_images, resize_uint8

MODEL_DIR, LOG = "model", "log.jsonl"
VIEWS = ("head", "wrist")


@dataclasses.dataclass(frozen=True)
class EncoderPretrainConfig(Config):
    data: str = ""  # a dataset directory (spacedex collect --out)
    # The backbone's sizes (image_size, patch_size, vision_width/layers/heads/mlp_ratio) are the
    # policy's, so the result loads as ``policy.backbone`` of a policy with this config.
    policy: PolicyConfig = dataclasses.field(default_factory=cpu_config)
    views: tuple[str, ...] = VIEWS
    frame_stride: int = 4  # every k-th frame of an episode: neighbours are near-duplicates
    max_images: int = 60_000
    held_out: float = 0.05  # share of episodes (the last ones) whose images only measure
    mask_ratio: float = 0.6  # SimMIM's share of masked patches
    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-3
    warmup_steps: int = 200
    weight_decay: float = 0.05
    seed: int = 0
    save_every: int = 250
    log_every: int = 50
    threads: int = 2

    def validate(self) -> None:
        check(bool(self.data), "data must name a dataset directory (spacedex collect --out)")
        check(
            len(self.views) > 0 and set(self.views) <= set(VIEWS),
            f"views={self.views!r}: expected one or more of {list(VIEWS)}",
        )
        check_range("mask_ratio", self.mask_ratio, 0.05, 0.95)
        check_range("held_out", self.held_out, 0.0, 0.5)
        for f in ("frame_stride", "max_images", "steps", "batch_size", "save_every"):
            check_range(f, getattr(self, f), 1)
        for f in ("log_every", "threads"):
            check_range(f, getattr(self, f), 1)
        check_range("warmup_steps", self.warmup_steps, 0)


class MaskedImageModel(nn.Module):
    """The backbone and SimMIM's one-layer prediction head (dropped after pretraining)."""

    def __init__(self, policy: PolicyConfig) -> None:
        super().__init__()
        self.patch = policy.patch_size
        random = dataclasses.replace(policy, backbone=None, require_pretrained_backbone=False)
        self.backbone = build_backbone(random)
        # The policy freezes the mask token (it never masks); here it is what is learned.
        self.backbone.embeddings.mask_token.requires_grad_(True)
        self.head = nn.Linear(policy.vision_width, 3 * self.patch**2)

    def patches(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> (B, P, p*p*3) in the backbone's patch order (row-major), each patch
        normalised to zero mean and unit variance (MAE's normalised-pixel target)."""
        b, c, s, _ = x.shape
        n, p = s // self.patch, self.patch
        t = x.reshape(b, c, n, p, n, p).permute(0, 2, 4, 3, 5, 1).reshape(b, n * n, p * p * c)
        mean, var = t.mean(-1, keepdim=True), t.var(-1, keepdim=True)
        return (t - mean) / (var + 1e-6).sqrt()

    def loss(self, x: torch.Tensor, masked: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, S, S) normalised images; masked: (B, P) bool. Mean squared error of the
        predicted pixels over the masked patches."""
        tokens = self.backbone(pixel_values=x, bool_masked_pos=masked).last_hidden_state[:, 1:]
        err = (self.head(tokens) - self.patches(x)).pow(2).mean(-1)
        return err[masked].mean()


def random_masks(n: int, patches: int, ratio: float, generator: torch.Generator) -> torch.Tensor:
    """(n, patches) bool, exactly round(ratio * patches) True per row (at least one)."""
    k = max(1, round(ratio * patches))
    ranks = torch.rand(n, patches, generator=generator).argsort(1).argsort(1)
    return ranks < k


def load_images(
    cfg: EncoderPretrainConfig, progress: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """(train, held-out) uint8 images (N, 3, S, S) at the policy's size, from every
    ``frame_stride``-th frame of each episode; the last ``held_out`` share of the episodes is
    held out. At most ``max_images`` in all, a seeded subset when there are more."""
    from tqdm import tqdm

    from spacedex.data.reader import DatasetReader

    reader = DatasetReader(cfg.data)
    if reader.n_episodes == 0:
        raise InputError(f"{cfg.data} holds no episodes to pretrain on")
    size = cfg.policy.image_size
    n_held = int(round(cfg.held_out * reader.n_episodes)) if reader.n_episodes > 1 else 0
    parts: list[list[torch.Tensor]] = [[], []]
    for e in tqdm(range(reader.n_episodes), desc="images", disable=not progress):
        a, b = reader.episode_range(e)
        rows = slice(a, b, cfg.frame_stride)
        views = []
        if "head" in cfg.views:
            head = reader.read("head_rgb", rows)  # (T, V, H, W, 3)
            views.append(head.reshape(-1, *head.shape[2:]))
        if "wrist" in cfg.views:
            views.append(reader.read("wrist_rgb", rows))
        rgb = torch.from_numpy(np.ascontiguousarray(np.concatenate(views)))
        parts[e >= reader.n_episodes - n_held].append(resize_uint8(rgb.permute(0, 3, 1, 2), size))
    train, held = (
        torch.cat(p) if p else torch.empty(0, 3, size, size, dtype=torch.uint8) for p in parts
    )
    if len(train) + len(held) > cfg.max_images:
        rng = np.random.default_rng(cfg.seed)
        keep = cfg.max_images * len(train) // (len(train) + len(held))
        train = train[np.sort(rng.choice(len(train), keep, replace=False))]
        held = held[np.sort(rng.choice(len(held), cfg.max_images - keep, replace=False))]
    return train, held


def _normalised(images: torch.Tensor, size: int) -> torch.Tensor:
    return resize_images(images.permute(0, 2, 3, 1), size)  # the policy's own pre-processing


def lr_at(cfg: EncoderPretrainConfig, step: int) -> float:
    from spacedex.perception.learned.training import warmup_cosine_lr

    return warmup_cosine_lr(cfg.lr, step, cfg.warmup_steps, cfg.steps)


@torch.no_grad()
def held_out_loss(
    model: MaskedImageModel, held: torch.Tensor, cfg: EncoderPretrainConfig
) -> float | None:
    """The loss on (up to 512 of) the held-out images under fixed masks: comparable across steps."""
    if len(held) == 0:
        return None
    model.eval()
    x = _normalised(held[:512], cfg.policy.image_size)
    g = torch.Generator().manual_seed(12345)
    loss = round(
        float(model.loss(x, random_masks(len(x), cfg.policy.n_patches, cfg.mask_ratio, g))), 5
    )
    model.train()
    return loss


def pretrain(cfg: EncoderPretrainConfig, out: str | Path, progress: bool = True) -> dict[str, Any]:
    """Pretrain, save ``OUT/model`` with its card; a summary dict. A rerun resumes."""
    from tqdm import tqdm

    from spacedex.perception.learned.training import resume_state, save_state

    out = Path(out)
    pin_settings(out / "pretrain_config.json", cfg.to_dict())
    torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    train_images, held = load_images(cfg, progress)
    if len(train_images) == 0:
        raise InputError(f"{cfg.data}: no training images (held_out={cfg.held_out} took them all)")
    t_load = time.perf_counter() - t0
    torch.manual_seed(cfg.seed)
    model = MaskedImageModel(cfg.policy)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start = resume_state(out, model, opt)
    model.train()
    size, n_patches = cfg.policy.image_size, cfg.policy.n_patches
    bar = tqdm(total=cfg.steps, initial=start, desc="pretrain-encoder", disable=not progress)
    t1, loss = time.perf_counter(), torch.tensor(float("nan"))
    for step in range(start, cfg.steps):
        # Batches and masks are drawn from (seed, step): a resumed run sees what a straight one would.
        g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
        idx = torch.randint(len(train_images), (cfg.batch_size,), generator=g)
        x = _normalised(train_images[idx], size)
        masked = random_masks(cfg.batch_size, n_patches, cfg.mask_ratio, g)
        for group in opt.param_groups:
            group["lr"] = lr_at(cfg, step)
        loss = model.loss(x, masked)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        bar.update()
        done = step + 1
        if done % cfg.log_every == 0 or done == cfg.steps:
            rec = {"step": done, "loss": round(float(loss.detach()), 5)}
            rec["held_out_loss"] = held_out_loss(model, held, cfg)
            append_jsonl(out / LOG, rec)
            bar.set_postfix(loss=rec["loss"])
        if done % cfg.save_every == 0 and done < cfg.steps:
            save_state(out, done, model, opt)
    bar.close()
    if start < cfg.steps or not (out / MODEL_DIR / "config.json").is_file():
        save_state(out, cfg.steps, model, opt)
        model.backbone.save_pretrained(out / MODEL_DIR)  # safetensors
    summary = {
        "out": str(out),
        "model": str(out / MODEL_DIR),
        "train_images": len(train_images),
        "held_out_images": len(held),
        "resumed_from": start,
        "steps": cfg.steps,
        "load_s": round(t_load, 1),
        "train_s": round(time.perf_counter() - t1, 1),
        "held_out_loss": held_out_loss(model, held, cfg),
        # The same loss from the untrained model: what the pretraining bought.
        "held_out_loss_at_init": _loss_at_init(cfg, held),
    }
    atomic_write_text(out / MODEL_DIR / "README.md", model_card(cfg, summary))
    atomic_write_json(out / "summary.json", summary)
    return summary


def _loss_at_init(cfg: EncoderPretrainConfig, held: torch.Tensor) -> float | None:
    torch.manual_seed(cfg.seed)
    return held_out_loss(MaskedImageModel(cfg.policy), held, cfg)


def model_card(cfg: EncoderPretrainConfig, summary: dict[str, Any]) -> str:
    p = cfg.policy
    return f"""---
library_name: transformers
tags: [spacedex, dinov2, masked-image-modeling, robotics]
---
# SpaceDex vision backbone, pretrained on the benchmark's renders

A `Dinov2Model` ({p.vision_layers} layers, width {p.vision_width}, {p.vision_heads} heads, patch
{p.patch_size}, {p.image_size} px: {p.n_patches} tokens) pretrained from random values by masked
image modelling (SimMIM-style: {cfg.mask_ratio:.0%} of the patches replaced by the mask token,
a linear head predicting their normalised pixels) on {summary["train_images"]} images
({", ".join(cfg.views)} cameras, every {cfg.frame_stride}th frame) of the dataset
`{cfg.data}`: training-split scenes only. {cfg.steps} steps of {cfg.batch_size}, AdamW lr
{cfg.lr}, weight decay {cfg.weight_decay}.

Masked-patch loss on {summary["held_out_images"]} images of held-out episodes: {summary["held_out_loss"]}
(the untrained model: {summary["held_out_loss_at_init"]}).

Use it as the policy's backbone (its sizes must match the policy config's):

    spacedex train --preset {p.name} --data DIR --out RUN --set policy.backbone={Path(summary["model"])} policy.freeze_backbone=true

Not measured here: whether it raises a trained controller's success.
"""


COMMAND = "pretrain-encoder"


def build_parser() -> argparse.ArgumentParser:
    d = EncoderPretrainConfig(data="-")
    p = argparse.ArgumentParser(prog=f"spacedex {COMMAND}", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="dataset directory (spacedex collect --out)")
    p.add_argument("--out", required=True, help="output directory (a rerun resumes)")
    p.add_argument("--preset", default="cpu", help="the policy preset whose backbone sizes to use")
    p.add_argument("--steps", type=int, default=d.steps, help="optimiser steps")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--mask-ratio", type=float, default=d.mask_ratio)
    p.add_argument("--frame-stride", type=int, default=d.frame_stride, help="every k-th frame")
    p.add_argument("--max-images", type=int, default=d.max_images)
    p.add_argument("--views", default=",".join(d.views), help="comma list of head,wrist")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--save-every", type=int, default=d.save_every, help="steps between states")
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads")
    p.add_argument(
        "--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
        help="PolicyConfig fields of the backbone, e.g. --set image_size=112 vision_width=192",
    )  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def parse_args(argv: list[str]) -> tuple[EncoderPretrainConfig, str, bool]:
    from spacedex.config import get_preset, parse_overrides
    from spacedex.errors import ConfigError

    a = build_parser().parse_args(argv)
    try:
        policy = get_preset("policy", a.preset).override(**parse_overrides(a.set))
        cfg = EncoderPretrainConfig(
            data=a.data, policy=policy, views=tuple(v for v in a.views.split(",") if v),
            frame_stride=a.frame_stride, max_images=a.max_images, mask_ratio=a.mask_ratio,
            steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
            save_every=a.save_every, threads=a.threads,
        )  # fmt: skip
    except ConfigError as e:
        raise InputError(str(e)) from e
    return cfg, a.out, not a.no_progress


def main(argv: list[str] | None = None) -> int:
    from spacedex.errors import run_json_job

    argv = sys.argv[1:] if argv is None else list(argv)

    def work():
        from spacedex.outputs import output_directory

        cfg, out, progress = parse_args(argv)
        if not progress:  # save_pretrained draws its own bar
            from transformers.utils import logging as hf_logging

            hf_logging.disable_progress_bar()
        with output_directory(out, COMMAND, legacy=("pretrain_config.json",)) as path:
            return pretrain(cfg, path, progress=progress)

    return run_json_job(f"spacedex {COMMAND}", work)


if __name__ == "__main__":
    raise SystemExit(main())
