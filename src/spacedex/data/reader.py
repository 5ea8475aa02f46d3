"""DatasetReader: read-only view of DIR/dataset.zarr up to its last complete episode."""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from spacedex.data.schema import EPISODE_ENDS, SCHEMA_VERSION, ZARR_NAME, frame_spec
from spacedex.errors import InputError

LOW_DIM_KEYS = ("tactile_raw", "tactile", "proprio", "action", "timestamp")


def valid_episode_ends(ends: np.ndarray, n_rows: int) -> np.ndarray:
    """Longest prefix of strictly increasing ends within the stored rows.

    An end that was being written when a writer was killed reads as the fill value (-1) or
    points past the rows actually stored; it and everything after it are ignored.
    """
    ends = np.asarray(ends, dtype=np.int64)
    prev = 0
    for i, e in enumerate(ends):
        if e <= prev or e > n_rows:
            return ends[:i].copy()
        prev = int(e)
    return ends.copy()


class DatasetReader:
    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        path = self.directory / ZARR_NAME
        if not (path / "zarr.json").is_file():
            raise InputError(f"{self.directory} holds no dataset: expected {path}")
        self.root = zarr.open_group(str(path), mode="r")
        attrs = dict(self.root.attrs)
        if attrs.get("schema_version") != SCHEMA_VERSION:
            raise InputError(
                f"{path} has schema_version {attrs.get('schema_version')!r}; "
                f"expected {SCHEMA_VERSION}"
            )
        self.image_size: int = int(attrs["image_size"])
        self.control_hz: float = float(attrs["control_hz"])
        data = self.root["data"]
        spec = frame_spec(self.image_size)
        missing = sorted(set(spec) - set(data.array_keys()))
        if missing:
            raise InputError(f"{path} lacks arrays {missing}")
        self.arrays: dict[str, Any] = {name: data[name] for name in spec}
        n_rows = min(a.shape[0] for a in self.arrays.values())
        self.episode_ends = valid_episode_ends(self.root[EPISODE_ENDS][:], n_rows)
        episodes = list(attrs.get("episodes", []))
        if len(episodes) < len(self.episode_ends):
            raise InputError(
                f"{path} has {len(self.episode_ends)} episode ends but only {len(episodes)} records"
            )
        self.episodes: list[dict[str, Any]] = episodes[: len(self.episode_ends)]

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.n_episodes else 0

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    def episode_range(self, i: int) -> tuple[int, int]:
        if not 0 <= i < self.n_episodes:
            raise InputError(f"episode {i} out of range; dataset has {self.n_episodes}")
        return int(self.episode_starts[i]), int(self.episode_ends[i])

    @cached_property
    def low_dim(self) -> dict[str, np.ndarray]:
        """Low-dimensional arrays of the complete episodes, loaded once (a few MB)."""
        n = self.n_frames
        return {k: np.asarray(self.arrays[k][:n]) for k in LOW_DIM_KEYS}

    def episode(self, i: int, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        start, end = self.episode_range(i)
        keys = keys or tuple(self.arrays)
        return {k: np.asarray(self.arrays[k][start:end]) for k in keys}

    def __repr__(self) -> str:
        return (
            f"DatasetReader({str(self.directory)!r}, episodes={self.n_episodes}, "
            f"frames={self.n_frames}, image_size={self.image_size})"
        )
