"""DatasetReader: read-only view of DIR/dataset.zarr up to its last complete episode.

Damage is reported, not hidden: a missing array, a per-frame shape or dtype other than the
schema's, an array shorter than the episodes recorded in ``meta/episode_ends``, an episode
record without a required field, a chunk file missing or of another size than the chunk index
records (``spacedex.data.integrity``; checked on open, one stat per chunk), or a chunk that no
longer decodes each raise ``InputError`` naming the episode and the key. A writer killed
mid-episode is not damage: its partial episode is simply not visible (see
``spacedex.data.writer``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from spacedex.data.integrity import DatasetDamaged, check_chunks, read_index
from spacedex.data.schema import (
    EPISODE_ENDS,
    SCHEMA_VERSION,
    ZARR_NAME,
    describe_robot,
    frame_spec,
    robot_layout,
    validate_episode_meta,
)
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


def settle_zarr_tasks(timeout: float = 30.0) -> None:
    """Let the chunk tasks of a failed zarr read finish and take their exceptions.

    Zarr decodes a selection's chunks concurrently on its own event-loop thread and
    ``asyncio.gather`` raises the first failure without cancelling or awaiting the others.
    Left alone they fail unobserved and, when the loop is closed at interpreter exit, asyncio
    prints "Task exception was never retrieved" / "Task was destroyed but it is pending!"
    with tracebacks after our one-line error.
    """
    from zarr.core import sync as zsync

    loop = zsync.loop[0]
    if loop is None or loop.is_closed() or not loop.is_running():
        return

    async def settle() -> None:
        me = asyncio.current_task()
        while rest := [t for t in asyncio.all_tasks() if t is not me]:
            await asyncio.gather(*rest, return_exceptions=True)

    # Best effort: the error being reported matters more than a slow or failed settle.
    with contextlib.suppress(Exception):
        asyncio.run_coroutine_threadsafe(settle(), loop).result(timeout)


def one_line(e: BaseException) -> str:
    return " ".join(f"{type(e).__name__}: {e}".split())


class DatasetReader:
    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)
        self.path = path = self.directory / ZARR_NAME
        if not (path / "zarr.json").is_file():
            raise InputError(f"{self.directory} holds no dataset: expected {path}")
        try:
            self.root = zarr.open_group(str(path), mode="r")
            attrs = dict(self.root.attrs)
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
            raise InputError(f"{path} cannot be opened ({type(e).__name__}: {e}); corrupt") from e
        if attrs.get("schema_version") != SCHEMA_VERSION:
            raise InputError(
                f"{path} has schema_version {attrs.get('schema_version')!r}; "
                f"expected {SCHEMA_VERSION}"
            )
        for key in ("image_size", "control_hz"):
            if key not in attrs:
                raise InputError(f"{path} lacks the root attribute {key!r}")
        self.image_size: int = int(attrs["image_size"])
        self.control_hz: float = float(attrs["control_hz"])
        self.robot: dict[str, Any] | None = attrs.get("robot")
        spec = frame_spec(self.image_size)
        try:
            data = self.root["data"]
            present = set(data.array_keys())
        except (KeyError, OSError, ValueError) as e:
            raise InputError(f"{path} lacks the group 'data' ({e})") from e
        missing = sorted(set(spec) - present)
        if missing:
            raise InputError(f"{path} lacks arrays {missing} (key 'data/{missing[0]}')")
        self.arrays: dict[str, Any] = {name: data[name] for name in spec}
        for name, (shape, dtype) in spec.items():
            a = self.arrays[name]
            if tuple(a.shape[1:]) != shape or a.dtype != dtype:
                raise InputError(
                    f"{path}: key 'data/{name}' stores frames of shape {tuple(a.shape[1:])} "
                    f"{a.dtype}; image_size={self.image_size} expects {shape} {dtype}"
                )
        try:
            raw_ends = self.root[EPISODE_ENDS][:]
        except KeyError as e:
            raise InputError(f"{path} lacks the key {EPISODE_ENDS!r}") from e
        except Exception as e:  # a chunk that does not decode: a library error, named here
            settle_zarr_tasks()
            raise InputError(
                f"{path}: key {EPISODE_ENDS!r} cannot be read ({one_line(e)}); corrupt"
            ) from e
        # Every array is resized before its episode's end is written, so a recorded end past
        # one array's rows means that array lost rows: damage, not an interrupted write.
        max_rows = max(a.shape[0] for a in self.arrays.values())
        self.episode_ends = valid_episode_ends(raw_ends, max_rows)
        for name, a in self.arrays.items():
            if len(self.episode_ends) and a.shape[0] < self.episode_ends[-1]:
                bad = int(np.searchsorted(self.episode_ends, a.shape[0], side="right"))
                raise InputError(
                    f"{path}: key 'data/{name}' holds {a.shape[0]} frames but episode {bad} ends "
                    f"at frame {int(self.episode_ends[bad])}; the dataset is truncated"
                )
        episodes = list(attrs.get("episodes", []))
        # A record is written just before its end, so at most one record lacks an end; more
        # means ends were lost (a missing chunk of meta/episode_ends reads as the fill value).
        if len(episodes) > len(self.episode_ends) + 1:
            k = len(self.episode_ends)
            raise InputError(
                f"{path} has {len(episodes)} episode records but key {EPISODE_ENDS!r} gives "
                f"only {k} valid ends: episode {k} onwards lost its end; the dataset is damaged"
            )
        if len(episodes) < len(self.episode_ends):
            raise InputError(
                f"{path} has {len(self.episode_ends)} episode ends but only {len(episodes)} "
                f"records: episode {len(episodes)} has no record"
            )
        self.episodes: list[dict[str, Any]] = episodes[: len(self.episode_ends)]
        for i, meta in enumerate(self.episodes):
            try:
                validate_episode_meta(meta)
            except InputError as e:
                raise InputError(f"{path}: episode {i}: {e}") from None
        # A missing chunk would read back as zeros: refuse it now (one stat per chunk file).
        self.chunk_index = read_index(path, attrs, self.n_episodes)
        check_chunks(path, self.arrays, self.episode_ends, self.chunk_index)

    # -- compatibility ----------------------------------------------------------------------
    def require(self, image_size: int | None = None, robot: dict | None | str = "current") -> None:
        """Refuse a dataset at another resolution or for another robot layout than asked for.

        ``robot="current"`` compares with this build's ``robot_layout()``; ``None`` skips it.
        """
        if image_size is not None and int(image_size) != self.image_size:
            raise InputError(
                f"{self.path} was written at image_size={self.image_size}; "
                f"image_size={image_size} was asked for (collect again at that resolution)"
            )
        want = robot_layout() if robot == "current" else robot
        if want is not None and self.robot is not None and self.robot != want:
            raise InputError(
                f"{self.path} was written for a robot with {describe_robot(self.robot)}; "
                f"expected {describe_robot(want)}"
            )

    # -- sizes ------------------------------------------------------------------------------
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

    def episode_of_row(self, row: int) -> int:
        return int(np.searchsorted(self.episode_ends, row, side="right"))

    # -- reading ----------------------------------------------------------------------------
    def read(self, key: str, rows: slice | int, episode: int | None = None) -> np.ndarray:
        """``arrays[key][rows]`` as numpy; a chunk that fails to decode names episode and key."""
        try:
            return np.asarray(self.arrays[key][rows])
        except Exception as e:  # zarr/blosc raise many types; all mean the same thing here
            settle_zarr_tasks()
            if episode is None:
                first = rows[0] if isinstance(rows, tuple) else rows
                start = first.start if isinstance(first, slice) else first
                episode = self.episode_of_row(int(start or 0))
            raise DatasetDamaged(
                f"{self.path}: episode {episode}, key 'data/{key}' cannot be read "
                f"({one_line(e)}); the dataset is corrupt"
            ) from e

    @cached_property
    def low_dim(self) -> dict[str, np.ndarray]:
        """Low-dimensional arrays of the complete episodes, loaded once (a few MB)."""
        n = self.n_frames
        out = {}
        for k in LOW_DIM_KEYS:
            try:
                out[k] = np.asarray(self.arrays[k][:n])
            except Exception:
                settle_zarr_tasks()
                # Find the damaged episode so the error names it.
                for i in range(self.n_episodes):
                    s, e = self.episode_range(i)
                    self.read(k, slice(s, e), episode=i)
                raise
        return out

    def episode(self, i: int, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        start, end = self.episode_range(i)
        keys = keys or tuple(self.arrays)
        unknown = sorted(set(keys) - set(self.arrays))
        if unknown:
            raise InputError(
                f"unknown dataset keys {unknown}; expected some of {list(self.arrays)}"
            )
        return {k: self.read(k, slice(start, end), episode=i) for k in keys}

    def verify(self) -> None:
        """Check every chunk's presence, size and checksum against the chunk index (presence
        and blosc header only where a chunk has no record), then decode every complete episode
        (slow on big datasets)."""
        check_chunks(self.path, self.arrays, self.episode_ends, self.chunk_index, checksums=True)
        for i in range(self.n_episodes):
            self.episode(i)

    def __repr__(self) -> str:
        return (
            f"DatasetReader({str(self.directory)!r}, episodes={self.n_episodes}, "
            f"frames={self.n_frames}, image_size={self.image_size})"
        )
