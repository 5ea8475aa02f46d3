"""Diagnostic: how well the low-dimensional observation alone predicts the demos' arm chunks.

    python tools/lowdim_probe.py TRAIN_DATASET HELDOUT_DATASET [--frames 0:60:3] [--steps 4000]

For frames 0, 3, ... of every episode it takes the selected view's mask geometry
(``spacedex.policy.vision.mask_geometry``), the view (one-hot) and the 7 arm joints, and the
demonstrated relative arm chunk over the executed prefix (``n_action_steps`` of the cpu preset).
It prints, per frame on the held-out set, the mean |error| (rad) of three predictors fitted on
the training set: holding still, the mean chunk of the 5 nearest training frames *of the same
frame index* (frame index is a feature the policy does not have), and a 2-layer MLP trained for
``--steps`` steps. A controller whose chunk error (tools/chunk_error.py) is well above the MLP's
is not reading the target's position from its inputs yet. docs/policy.md reports it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import spacedex  # noqa: F401  (headless GL before mujoco)
from spacedex.data.sequence import SequenceDataset
from spacedex.policy.config import cpu_config
from spacedex.policy.vision import mask_geometry


def load(path: str, frames: list[int], k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features, relative arm chunks flattened, frame index) of the listed frames."""
    cfg = cpu_config()
    ds = SequenceDataset.from_config(path, cfg)
    feats, chunks, index = [], [], []
    for ep in range(len(ds.episode_ids)):
        samples = ds.episode_samples(ep)
        for f in (f for f in frames if f < len(samples)):
            s = ds[samples[f]]
            joints = s["proprio"][0].numpy()[: cfg.n_arm]
            geometry = mask_geometry(s["head_mask"][:1]).numpy()[0]
            feats.append(
                np.concatenate([geometry, np.eye(cfg.n_head_views)[int(s["view"])], joints])
            )
            chunks.append((s["action"].numpy()[:k, : cfg.n_arm] - joints).ravel())
            index.append(f)
    return np.array(feats, np.float32), np.array(chunks, np.float32), np.array(index)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("train")
    p.add_argument("heldout")
    p.add_argument("--frames", default="0:60:3", help="A:B:STEP")
    p.add_argument("--steps", type=int, default=4000)
    a = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    frames = list(range(*(int(x) for x in a.frames.split(":"))))
    k = cpu_config().n_action_steps
    x_tr, y_tr, f_tr = load(a.train, frames, k)
    x_te, y_te, f_te = load(a.heldout, frames, k)

    knn = np.empty_like(y_te)
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-3
    for i in range(len(x_te)):
        same = np.flatnonzero(f_tr == f_te[i])
        d = np.linalg.norm((x_tr[same] - x_te[i]) / sd, axis=1)
        knn[i] = y_tr[same[np.argsort(d)[:5]]].mean(0)

    scale = float(np.abs(y_tr).max())
    net = torch.nn.Sequential(
        torch.nn.Linear(x_tr.shape[1], 256),
        torch.nn.GELU(),
        torch.nn.Linear(256, 256),
        torch.nn.GELU(),
        torch.nn.Linear(256, y_tr.shape[1]),
    )
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    xt, yt = torch.from_numpy((x_tr - mu) / sd), torch.from_numpy(y_tr / scale)
    for _ in range(a.steps):
        i = torch.randint(0, len(xt), (128,))
        loss = ((net(xt[i]) - yt[i]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        mlp = net(torch.from_numpy((x_te - mu) / sd)).numpy() * scale

    def err(pred: np.ndarray, rows: np.ndarray) -> float:
        return round(float(np.abs(pred[rows] - y_te[rows]).mean()), 3)

    out = {}
    for f in [*sorted(set(f_te.tolist())), "all"]:
        rows = np.ones(len(f_te), bool) if f == "all" else f_te == f
        out["all" if f == "all" else f"frame {f}"] = {
            "hold": err(np.zeros_like(y_te), rows),
            "knn5_same_frame": err(knn, rows),
            "mlp": err(mlp, rows),
            "n": int(rows.sum()),
        }
    print(json.dumps({"train": a.train, "heldout": a.heldout, "arm_error_rad": out}, indent=2))


if __name__ == "__main__":
    main()
