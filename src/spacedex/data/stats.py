"""Normalisation statistics of a dataset, computed once and kept in DIR/stats.safetensors."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save

from spacedex.data.reader import DatasetReader
from spacedex.data.schema import STATS_NAME
from spacedex.errors import InputError
from spacedex.io import atomic_write_bytes

STAT_KEYS = ("action", "proprio", "tactile")


def stats_rows(reader: DatasetReader) -> np.ndarray:
    """Rows the statistics cover: successful episodes (recovery included), so that failures
    stored with --keep-failures do not widen the ranges; all rows if none succeeded."""
    keep = [i for i, m in enumerate(reader.episodes) if m.get("success", True)]
    if not keep:
        keep = list(range(reader.n_episodes))
    return np.concatenate([np.arange(*reader.episode_range(i)) for i in keep])


def compute_stats(reader: DatasetReader) -> dict[str, torch.Tensor]:
    """Per-dimension min, max, mean and std over the frames of :func:`stats_rows`."""
    if reader.n_frames == 0:
        raise InputError(f"{reader.directory} has no complete episode to compute statistics from")
    rows = stats_rows(reader)
    out: dict[str, torch.Tensor] = {}
    for key in STAT_KEYS:
        x = reader.low_dim[key][rows].astype(np.float64)
        for name, v in (
            ("min", x.min(0)),
            ("max", x.max(0)),
            ("mean", x.mean(0)),
            ("std", x.std(0)),
        ):
            out[f"{key}.{name}"] = torch.from_numpy(v.astype(np.float32))
    return out


def save_stats(directory: str | os.PathLike, stats: dict[str, torch.Tensor], n_frames: int) -> Path:
    data = save({k: v.contiguous() for k, v in stats.items()}, metadata={"n_frames": str(n_frames)})
    return atomic_write_bytes(Path(directory) / STATS_NAME, data)


def load_stats(directory: str | os.PathLike, recompute: bool = False) -> dict[str, torch.Tensor]:
    """Statistics of the dataset in ``directory``; computed and saved on first use.

    They are recomputed when the dataset has grown since they were saved, so a resumed
    collection never trains with stale ranges.
    """
    directory = Path(directory)
    path = directory / STATS_NAME
    reader = DatasetReader(directory)
    if path.is_file() and not recompute:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            if meta.get("n_frames") == str(reader.n_frames):
                return {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    stats = compute_stats(reader)
    save_stats(directory, stats, reader.n_frames)
    return stats
