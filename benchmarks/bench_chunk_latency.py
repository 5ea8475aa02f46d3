"""Latency of one 32 × 22 action chunk (16 DDIM steps), with the observation keys and values
cached once per chunk against recomputing them at every denoising step, in the same run.

Runs any policy preset at batch 1 on CPU or GPU; the `paper` preset is built with random
weights (`allow_random_init`) since latency does not depend on the values. Prints JSON with the
device name.

    python benchmarks/bench_chunk_latency.py --preset paper --device cpu --rounds 2
    python benchmarks/bench_chunk_latency.py --preset paper --device cuda --rounds 20
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from spacedex.config import get_preset
from spacedex.policy import SpaceDexPolicy, prepare_observation
from spacedex.policy.normalizer import unit_stats


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = get_preset("policy", args.preset)
    if hasattr(cfg, "allow_random_init"):
        cfg = cfg.override(allow_random_init=True)
    policy = SpaceDexPolicy(cfg, load_pretrained=False).to(device).eval()
    dtype = getattr(torch, args.dtype)
    n = cfg.image_size
    obs = {
        "head_rgb": torch.randint(0, 256, (3, n, n, 3), dtype=torch.uint8).numpy(),
        "head_mask": (torch.rand(3, n, n) > 0.8).to(torch.uint8).numpy(),
        "wrist_rgb": torch.randint(0, 256, (n, n, 3), dtype=torch.uint8).numpy(),
        "tactile": torch.zeros(cfg.tactile_dim).numpy(),
        "proprio": torch.zeros(cfg.proprio_dim).numpy(),
        "view": 1,
    }
    batch, _ = prepare_observation(obs, cfg)
    batch = {k: v.to(device) for k, v in batch.items()}
    # Unit statistics: the values only rescale inputs and outputs, not the cost.
    stats = unit_stats(cfg)
    policy.set_normalization({k: v.to(device) for k, v in stats.items()})

    def run(cache: bool) -> float:
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        with (
            torch.no_grad(),
            torch.autocast(device.type, dtype=dtype, enabled=dtype != torch.float32),
        ):
            policy.sample_actions(
                batch, torch.Generator(device="cpu").manual_seed(0), cache_kv=cache
            )
        if device.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - t

    run(True)  # warm-up
    cached, recomputed = [], []
    for _ in range(args.rounds):
        cached.append(run(True))
        recomputed.append(run(False))
    print(
        json.dumps(
            {
                "benchmark": "chunk_latency",
                "preset": args.preset,
                "device": _device_name(device),
                "threads": args.threads,
                "dtype": args.dtype,
                "params_m": round(sum(p.numel() for p in policy.parameters()) / 1e6, 1),
                "image_size": n,
                "inference_steps": cfg.num_inference_steps,
                "chunk_s_cached_kv": round(statistics.median(cached), 4),
                "chunk_s_recomputed_kv": round(statistics.median(recomputed), 4),
                "speedup": round(statistics.median(recomputed) / statistics.median(cached), 3),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
