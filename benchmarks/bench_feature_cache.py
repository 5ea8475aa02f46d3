"""Training samples/s of a frozen-backbone policy: encoding the images every step (baseline)
against the backbone's tokens cached per frame (``spacedex.policy.feature_cache``).

The same model, the same batch, both in this process and interleaved round by round, so load
from other processes hits both alike; medians are reported. Also reports how fast the one-off
encoding runs (what the cache costs, per frame), and the tokens' bytes per frame. Prints one
JSON object.

    python benchmarks/bench_feature_cache.py --preset cpu --threads 2
    python benchmarks/bench_feature_cache.py --preset cpu --threads 2 \
        --set image_size=126 vision_width=192 vision_heads=3 vision_layers=6   # a 126 px encoder
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

from bench_policy import _batch  # the same synthetic batch (benchmarks/ is on sys.path)
from spacedex.config import get_preset, parse_overrides
from spacedex.policy import SpaceDexPolicy
from spacedex.policy.feature_cache import STORE_DTYPE, encode_frames
from spacedex.policy.normalizer import unit_stats


def _tokens(policy: SpaceDexPolicy, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The batch as training on the cache sees it: the stored tokens in place of the images."""
    b, t = batch["head_rgb"].shape[:2]
    head, wrist = encode_frames(
        policy.obs_encoder.vision, batch["head_rgb"].flatten(0, 1).numpy(),
        batch["wrist_rgb"].flatten(0, 1).numpy(),
    )  # fmt: skip
    out = {k: v for k, v in batch.items() if k not in ("head_rgb", "wrist_rgb")}
    out["head_tokens"] = torch.from_numpy(head).view(b, t, *head.shape[1:])
    out["wrist_tokens"] = torch.from_numpy(wrist).view(b, t, *wrist.shape[1:])
    return out


def _step_s(policy, opt, batch) -> float:
    t = time.perf_counter()
    loss = policy(batch)["loss"]
    loss.backward()
    opt.step()
    opt.zero_grad(set_to_none=True)
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="PolicyConfig fields")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--source-size", type=int, default=128, help="stored image size (px)")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="tiny sizes, 2 rounds (CI)")
    a = p.parse_args()
    over = {**parse_overrides(a.set), "freeze_backbone": True}
    if a.quick:
        over.update(image_size=28, vision_width=32, vision_layers=1, vision_heads=2, d_model=32,
                    xattn_heads=2, dit_layers=1, dit_heads=2, horizon=8, n_action_steps=4)  # fmt: skip
        a.batch_size, a.source_size, a.rounds = 8, 32, 2
    torch.set_num_threads(a.threads)
    cfg = get_preset("policy", a.preset).override(**over)
    torch.manual_seed(0)
    policy = SpaceDexPolicy(cfg)
    policy.set_normalization(unit_stats(cfg))
    policy.train()
    opt = torch.optim.AdamW([q for q in policy.parameters() if q.requires_grad], lr=1e-4)
    images = _batch(cfg, a.batch_size, a.source_size)
    t = time.perf_counter()
    tokens = _tokens(policy, images)
    encode_s = time.perf_counter() - t
    _step_s(policy, opt, images), _step_s(policy, opt, tokens)  # warm-up
    every, cached = [], []
    for _ in range(a.rounds):
        every.append(_step_s(policy, opt, images))
        cached.append(_step_s(policy, opt, tokens))
    b = a.batch_size
    rate_every, rate_cached = b / statistics.median(every), b / statistics.median(cached)
    frame_bytes = 2 * cfg.n_patches * cfg.vision_width * np.dtype(STORE_DTYPE).itemsize
    print(json.dumps({
        "benchmark": "feature_cache", "preset": a.preset, "overrides": a.set, "quick": a.quick,
        "image_size": cfg.image_size, "n_patches": cfg.n_patches, "vision_width": cfg.vision_width,
        "vision_layers": cfg.vision_layers, "batch_size": b, "threads": a.threads,
        "baseline_samples_per_s": round(rate_every, 1),
        "cached_samples_per_s": round(rate_cached, 1),
        "speedup": round(rate_cached / rate_every, 2),
        "encode_frames_per_s": round(b * cfg.n_obs_steps / encode_s, 1),
        "cache_bytes_per_frame": frame_bytes,
        "machine": platform.processor() or platform.machine(),
    }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
