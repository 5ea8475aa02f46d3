"""Diagnostic: how far a checkpoint's sampled chunks are from the demonstrations it trained on.

    python tools/chunk_error.py CHECKPOINT DATASET [--frames 0,30,80] [--episodes 12]
        [--set num_inference_steps=1]

For a spread of episodes and frames, it samples one chunk from the stored observation and
prints the mean |sampled - demonstrated| arm-joint error (rad) over the executed prefix
(``n_action_steps``), next to two references: holding the current joints ("hold"), and
"knn", the mean relative chunk of the 5 frames of *other* episodes whose 22 joint positions
are nearest (no images at all). A policy that does not beat "hold" has not learned the
demonstrations' motion; one that does not beat "knn" uses its images for nothing yet.
docs/policy.md reports it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.config import parse_overrides
from spacedex.data.sequence import SequenceDataset
from spacedex.policy import load_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("dataset")
    p.add_argument("--frames", default="0,30,80")
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--set", nargs="*", default=[], help="run-time policy fields, KEY=VALUE")
    a = p.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(a.checkpoint, **parse_overrides(a.set)).eval()
    cfg = policy.cfg
    ds = SequenceDataset.from_config(a.dataset, cfg)
    n_arm, k = cfg.n_arm, cfg.n_action_steps
    low, ends = ds.reader.low_dim, ds.reader.episode_ends
    proprio, action = low["proprio"], low["action"]
    row_episode = np.searchsorted(ends, np.arange(len(proprio)), side="right")

    def knn_chunk(row: int) -> np.ndarray:
        """Mean relative arm chunk of the 5 nearest frames (joint space) of other episodes."""
        other = np.flatnonzero(row_episode != row_episode[row])
        dist = np.linalg.norm(proprio[other] - proprio[row], axis=1)
        rel = []
        for j in other[np.argsort(dist)[:5]]:
            last = ends[row_episode[j]] - 1
            rows = np.minimum(np.arange(j, j + k), last)
            rel.append(action[rows, :n_arm] - proprio[j, :n_arm])
        return proprio[row, :n_arm] + np.mean(rel, axis=0)

    picked = np.linspace(0, len(ds.episode_ids) - 1, min(a.episodes, len(ds.episode_ids)))
    rows: dict[int, dict[str, list[float]]] = {}
    for ep in picked.astype(int):
        samples = ds.episode_samples(ep)
        for f in (int(x) for x in a.frames.split(",")):
            if f >= len(samples):
                continue
            s = ds[samples[f]]
            view = int(s["view"])
            head = np.zeros((cfg.n_head_views, *s["head_rgb"].shape[1:]), np.uint8)
            mask = np.zeros((cfg.n_head_views, *s["head_mask"].shape[1:]), np.uint8)
            head[view], mask[view] = s["head_rgb"][0].numpy(), s["head_mask"][0].numpy()
            obs = {
                "head_rgb": head,
                "head_mask": mask,
                "wrist_rgb": s["wrist_rgb"][0].numpy(),
                "proprio": s["proprio"][0].numpy(),
                "tactile": s["tactile"][0].numpy(),
                "view": view,
            }
            chunk = policy.predict_chunk(obs, seed=0)[:k, :n_arm]
            demo = s["action"].numpy()[:k, :n_arm]
            hold = obs["proprio"][None, :n_arm]
            r = rows.setdefault(f, {"policy": [], "hold": [], "knn": []})
            r["policy"].append(float(np.abs(chunk - demo).mean()))
            r["hold"].append(float(np.abs(hold - demo).mean()))
            r["knn"].append(float(np.abs(knn_chunk(ds.episode_rows(ep)[f]) - demo).mean()))
    out = {
        f"frame {f}": {m: round(float(np.mean(v)), 3) for m, v in r.items()} | {"n": len(r["hold"])}
        for f, r in sorted(rows.items())
    }
    out["all"] = {
        m: round(float(np.mean([x for r in rows.values() for x in r[m]])), 3)
        for m in ("policy", "hold", "knn")
    }
    print(json.dumps({"checkpoint": a.checkpoint, "arm_error_rad": out}, indent=2))


if __name__ == "__main__":
    main()
