"""The learned segmenter's training loop: render labelled frames, then fit the network.

Layout of ``OUT`` (``spacedex train-perception --out OUT``)::

    frames/seed_NNNNNNN.npz   labelled head views of one expert episode (render.py)
    train_config.json         the settings; a resume with other values is refused
    state/step_NNNNNNN/       weights + AdamW moments (safetensors), optimizer numbers (JSON)
    state/latest.json         {"step": N, "dir": "step_NNNNNNN"}, written after the state
    log.jsonl                 losses every ``log_every`` steps
    model/                    the final network (config.json + model.safetensors)

A killed run resumes from ``state/latest.json``; batches are drawn from (seed, step), so the
resumed run sees the same batches a straight run would.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import threading
import time
from pathlib import Path
from queue import Queue
from typing import Any

import torch
import torch.nn.functional as F

from spacedex.config import Config, check_range
from spacedex.errors import InputError
from spacedex.io import append_jsonl, atomic_write_bytes, atomic_write_json, pin_settings
from spacedex.perception.learned.examples import ExampleSampler
from spacedex.perception.learned.net import MaskNet, MaskNetConfig
from spacedex.perception.learned.render import load_frames, render_frames

STATE_DIR, LATEST, MODEL_DIR, LOG = "state", "latest.json", "model", "log.jsonl"


@dataclasses.dataclass(frozen=True)
class PerceptionTrainConfig(Config):
    episodes: int = 48  # expert episodes rendered (train split, seeds render.SEED_BASE + i)
    render_every: int = 3  # control steps between kept frames
    render_workers: int = 2
    steps: int = 2500
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    save_every: int = 250
    log_every: int = 50
    threads: int = 2
    net: MaskNetConfig = dataclasses.field(default_factory=MaskNetConfig)

    def validate(self) -> None:
        for f in ("episodes", "render_every", "render_workers", "steps", "batch_size"):
            check_range(f, getattr(self, f), 1)
        for f in ("save_every", "log_every", "threads"):
            check_range(f, getattr(self, f), 1)
        check_range("lr", self.lr, 1e-6, 1.0)
        check_range("weight_decay", self.weight_decay, 0.0, 1.0)
        check_range("seed", self.seed, 0)


def loss_terms(
    net: MaskNet, x: torch.Tensor, label: torch.Tensor, presence: torch.Tensor
) -> dict[str, torch.Tensor]:
    """BCE + soft dice on the mask (dice on present objects only), BCE on presence."""
    logits, pres = net(x)
    bce = F.binary_cross_entropy_with_logits(logits, label)
    prob = torch.sigmoid(logits)
    inter = (prob * label).sum(dim=(1, 2))
    dice = 1 - (2 * inter + 1) / (prob.sum(dim=(1, 2)) + label.sum(dim=(1, 2)) + 1)
    present = presence > 0
    dice = dice[present].mean() if present.any() else logits.sum() * 0
    p_bce = F.binary_cross_entropy_with_logits(pres, presence)
    return {"loss": bce + dice + 0.5 * p_bce, "mask_bce": bce, "dice": dice, "presence_bce": p_bce}


def warmup_cosine_lr(lr: float, step: int, warmup: int, steps: int) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to 1 % at ``steps`` (a pure
    function of the step, so a resume needs no scheduler state)."""
    if step < warmup:
        return lr * (step + 1) / warmup
    t = (step - warmup) / max(1, steps - warmup)
    return lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * t)))


def lr_at(cfg: PerceptionTrainConfig, step: int) -> float:
    """:func:`warmup_cosine_lr` with the warm-up over the first 5 % of the steps."""
    return warmup_cosine_lr(cfg.lr, step, max(1, cfg.steps // 20), cfg.steps)


def save_state(out: Path, step: int, net: torch.nn.Module, opt: torch.optim.Optimizer) -> None:
    """Weights and AdamW moments as safetensors, the optimizer's numbers as JSON (no pickle), in
    ``out/state/step_N/``; ``out/state/latest.json`` names it once written (one state kept)."""
    from safetensors.torch import save

    d = out / STATE_DIR / f"step_{step:07d}"
    d.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v.detach().clone() for k, v in net.state_dict().items()}
    osd = opt.state_dict()
    for pid, st in osd["state"].items():
        for k, v in st.items():
            tensors[f"opt.{pid}.{k}"] = torch.as_tensor(v).detach().clone()
    atomic_write_bytes(d / "state.safetensors", save(tensors))
    atomic_write_json(d / "optimizer.json", osd["param_groups"])
    old = latest_state(out)
    atomic_write_json(out / STATE_DIR / LATEST, {"step": step, "dir": d.name})
    if old is not None and old[1] != d.name:  # keep one state: the last
        shutil.rmtree(out / STATE_DIR / old[1], ignore_errors=True)


def load_state(d: Path, net: torch.nn.Module, opt: torch.optim.Optimizer) -> None:
    from safetensors.torch import load_file

    try:
        tensors = load_file(str(d / "state.safetensors"))
        groups = json.loads((d / "optimizer.json").read_text(encoding="utf-8"))
        net.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
        state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in tensors.items():
            if k.startswith("opt."):
                _, pid, name = k.split(".", 2)
                state.setdefault(int(pid), {})[name] = v
        opt.load_state_dict({"state": state, "param_groups": groups})
    except (OSError, ValueError, KeyError, RuntimeError) as e:
        raise InputError(f"{d} cannot be resumed from ({str(e)[:200]}); use a new --out") from None


def resume_state(out: Path, net: torch.nn.Module, opt: torch.optim.Optimizer) -> int:
    """Load ``out``'s last saved state into ``net`` and ``opt``; the step it was saved at (0
    when there is none)."""
    latest = latest_state(out)
    if latest is None:
        return 0
    load_state(out / STATE_DIR / latest[1], net, opt)
    return latest[0]


def latest_state(out: Path) -> tuple[int, str] | None:
    """(step, directory name) of ``out``'s last saved state, or None."""
    p = out / STATE_DIR / LATEST
    if not p.is_file():
        return None
    try:
        info = json.loads(p.read_text(encoding="utf-8"))
        return int(info["step"]), str(info["dir"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f'{p} cannot be read ({e}); expected {{"step": N, "dir": ...}}') from None


def _prefetch(sampler: ExampleSampler, cfg: PerceptionTrainConfig, start: int) -> Queue:
    """Batches for steps start.. drawn on a thread, two ahead of the optimiser."""
    q: Queue = Queue(maxsize=2)

    def work() -> None:
        for step in range(start, cfg.steps):
            q.put(sampler.batch(cfg.batch_size, seed=cfg.seed * 1_000_003 + step))

    threading.Thread(target=work, name="perception-batches", daemon=True).start()
    return q


def train(cfg: PerceptionTrainConfig, out: str | Path, progress: bool = True) -> dict[str, Any]:
    """Render (what is missing), fit, save ``OUT/model``; a summary dict."""
    from tqdm import tqdm

    out = Path(out)
    pin_settings(out / "train_config.json", cfg.to_dict())
    torch.set_num_threads(cfg.threads)
    t0 = time.perf_counter()
    paths = render_frames(
        out, cfg.episodes, cfg.render_every, cfg.render_workers, progress=progress
    )
    t_render = time.perf_counter() - t0
    sampler = ExampleSampler(load_frames(paths), cfg.net)
    torch.manual_seed(cfg.seed)
    net = MaskNet(cfg.net)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start = resume_state(out, net, opt)
    net.train()
    q = _prefetch(sampler, cfg, start)
    bar = tqdm(total=cfg.steps, initial=start, desc="train-perception", disable=not progress)
    t1 = time.perf_counter()
    terms: dict[str, torch.Tensor] = {}
    for step in range(start, cfg.steps):
        x, label, presence = q.get()
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, step)
        terms = loss_terms(net, x, label, presence)
        opt.zero_grad(set_to_none=True)
        terms["loss"].backward()
        opt.step()
        bar.update()
        done = step + 1
        if done % cfg.log_every == 0 or done == cfg.steps:
            rec = {"step": done, **{k: round(float(v.detach()), 5) for k, v in terms.items()}}
            append_jsonl(out / LOG, rec)
            bar.set_postfix(loss=rec["loss"])
        if done % cfg.save_every == 0 and done < cfg.steps:
            save_state(out, done, net, opt)
    bar.close()
    if start < cfg.steps or not (out / MODEL_DIR).is_dir():
        save_state(out, cfg.steps, net, opt)
        net.eval().save_pretrained(
            out / MODEL_DIR,
            extra={"trained_on": {"episodes": cfg.episodes, "images": len(sampler.rgb),
                                  "steps": cfg.steps, "split": "train"}},
        )  # fmt: skip
    summary = {
        "out": str(out),
        "images": int(len(sampler.rgb)),
        "segment_pairs": int(len(sampler.seg_pairs)),
        "track_pairs": int(len(sampler.track_pairs)),
        "hidden_share": round(sampler.negative_share(), 4),
        "resumed_from": start,
        "steps": cfg.steps,
        "render_s": round(t_render, 1),
        "train_s": round(time.perf_counter() - t1, 1),
        "last": {k: round(float(v.detach()), 4) for k, v in terms.items()},
    }
    atomic_write_json(out / "summary.json", summary)
    return summary


def read_log(out: str | Path) -> list[dict]:
    p = Path(out) / LOG
    return [json.loads(line) for line in p.read_text().splitlines()] if p.is_file() else []
