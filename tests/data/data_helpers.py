"""Synthetic datasets for tests only: random images, smooth joint trajectories. Never a result."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spacedex.data import DatasetWriter


def synthetic_episode(
    length: int, image_size: int, seed: int, view: int = 1
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(length, dtype=np.float64)
    phase = rng.uniform(0, np.pi, 22)
    action = (0.5 * np.sin(t[:, None] / 8.0 + phase) + 0.1 * seed).astype(np.float32)
    proprio = np.concatenate([action[:1], action[:-1]]).astype(np.float32)
    mask = np.zeros((length, 3, image_size, image_size), np.uint8)
    c = image_size // 2
    mask[:, view, c - 4 : c + 4, c - 4 : c + 4] = 1  # the target is largest in `view`
    mask[:, (view + 1) % 3, c : c + 2, c : c + 2] = 1
    raw = rng.uniform(0, 0.5, (length, 60)).astype(np.float32)
    return {
        "head_rgb": rng.integers(0, 256, (length, 3, image_size, image_size, 3), dtype=np.uint8),
        "head_mask": mask,
        "wrist_rgb": rng.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8),
        "tactile_raw": raw,
        "tactile": np.linalg.norm(raw.reshape(length, 5, 4, 3), axis=-1)
        .mean(-1)
        .astype(np.float32),
        "proprio": proprio,
        "action": action,
        "timestamp": t / 20.0,
    }


def episode_meta(seed: int, perturbation: str | None = None, success: bool = True) -> dict:
    return {
        "instruction": f"pick up the red box {seed}",
        "object": "red_box",
        "category": "cuboid",
        "layer": 1 + seed % 3,
        "shelf_variant": "a",
        "seed": seed,
        "success": success,
        "perturbation": perturbation,
        "perturbation_step": None if perturbation is None else 3,
    }


def write_synthetic_dataset(
    directory: Path,
    n_episodes: int = 4,
    length: int = 12,
    image_size: int = 32,
    recovery: tuple[int, ...] = (),
    failures: tuple[int, ...] = (),
) -> Path:
    with DatasetWriter(directory, image_size=image_size, control_hz=20.0) as w:
        for i in range(n_episodes):
            pert = "drop" if i in recovery else None
            w.add_episode(
                synthetic_episode(length + i, image_size, seed=i, view=i % 3),
                episode_meta(i, pert, success=i not in failures),
            )
    return directory


def killed_writer(directory: str, kill_at: str) -> None:
    """Child process: write one episode, then SIGKILL itself inside the second one."""
    import os
    import signal

    import zarr

    from spacedex.data import writer as writer_mod

    # Kill the process in the middle of the second episode's write.
    orig_setitem = zarr.Array.__setitem__

    def setitem(self, key, value):
        orig_setitem(self, key, value)
        if self.path.endswith(kill_at) and w.n_episodes == 1:
            os.kill(os.getpid(), signal.SIGKILL)

    zarr.Array.__setitem__ = setitem
    w = writer_mod.DatasetWriter(directory, image_size=32, control_hz=20.0)
    w.add_episode(synthetic_episode(6, 32, seed=0), episode_meta(0))
    w.add_episode(synthetic_episode(7, 32, seed=1), episode_meta(1))
