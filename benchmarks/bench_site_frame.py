"""Cost of the "site" action frame against the chunk it converts, measured in the same run.

Decoding one 32-step chunk of grasp-site rows into joint targets (6 IK iterations per step, free
and with the shelf-clearance limit) is compared with sampling that chunk from the `cpu` preset
(16 DDIM steps, random weights: the cost does not depend on the values). Encoding a training
batch (64 × 32 rows, forward kinematics) is compared with one training step of the same policy
at batch 64. Prints JSON.

    python benchmarks/bench_site_frame.py --rounds 5
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

from spacedex.config import get_preset
from spacedex.policy import SpaceDexPolicy
from spacedex.policy.normalizer import unit_stats
from spacedex.policy.site_frame import SiteFrame
from spacedex.sim.robot import home_qpos


def _median_ms(fn, rounds: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return round(1e3 * statistics.median(times), 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = get_preset("policy", "cpu").override(action_frame="site")
    policy = SpaceDexPolicy(cfg, load_pretrained=False)
    policy.set_normalization(unit_stats(cfg))
    q = home_qpos().astype(np.float64)
    free, shelf = SiteFrame(), SiteFrame(shelf_variant="steel_lipped")
    # A chunk that sweeps every arm joint 0.3 rad away from home: the IK has to track it (a
    # chunk that holds still converges at once and would understate the cost).
    ramp = np.tile(q, (cfg.horizon, 1))
    ramp[:, :7] += np.linspace(0.0, 0.3, cfg.horizon)[:, None]
    rows = free.encode(ramp, q)
    batch = _batch(cfg, 64, q)
    sample_batch = {k: v[:1] for k, v in batch.items() if k != "action"}
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def train_step() -> None:
        policy.train()
        loss = policy.compute_loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    actions = batch["action"].numpy()
    proprio = batch["proprio"][:, -1].numpy()
    out = {
        "benchmark": "site_frame",
        "machine": platform.processor() or platform.machine(),
        "threads": args.threads,
        "rounds": args.rounds,
        "decode_chunk_free_ms": _median_ms(lambda: free.decode(rows, q), args.rounds),
        "decode_chunk_shelf_ms": _median_ms(lambda: shelf.decode(rows, q), args.rounds),
        "baseline_sample_chunk_ms": _median_ms(
            lambda: policy.eval().sample_actions(sample_batch), args.rounds
        ),
        "encode_batch64_ms": _median_ms(lambda: free.encode(actions, proprio), args.rounds),
        "baseline_train_step_batch64_ms": _median_ms(train_step, args.rounds),
    }
    out["decode_over_sampling"] = round(
        out["decode_chunk_free_ms"] / out["baseline_sample_chunk_ms"], 3
    )
    out["encode_over_train_step"] = round(
        out["encode_batch64_ms"] / out["baseline_train_step_batch64_ms"], 3
    )
    print(json.dumps(out))


def _batch(cfg, b: int, q: np.ndarray) -> dict[str, torch.Tensor]:
    """Random images, the home joints, and joint-target chunks within 0.3 rad of them."""
    g = torch.Generator().manual_seed(0)
    n, t = cfg.image_size, cfg.n_obs_steps
    home = torch.from_numpy(q).float()
    return {
        "head_rgb": torch.randint(0, 256, (b, t, n, n, 3), dtype=torch.uint8, generator=g),
        "head_mask": torch.randint(0, 2, (b, t, n, n), dtype=torch.uint8, generator=g),
        "wrist_rgb": torch.randint(0, 256, (b, t, n, n, 3), dtype=torch.uint8, generator=g),
        "proprio": home.expand(b, t, -1).clone(),
        "tactile": torch.zeros(b, t, cfg.tactile_dim),
        "view": torch.ones(b, dtype=torch.long),
        "action": home + 0.3 * (torch.rand(b, cfg.horizon, len(q), generator=g) * 2 - 1),
    }


if __name__ == "__main__":
    main()
