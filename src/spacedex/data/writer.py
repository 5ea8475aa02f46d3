"""DatasetWriter: appends episodes to DIR/dataset.zarr so that a killed writer loses nothing.

Order of writes for one episode: the ``data/`` arrays, then the episode record (root attrs),
then ``meta/episode_ends``. Readers only trust frames below the last valid episode end, so a
kill at any point leaves a dataset that ends at the last complete episode. Re-opening the
directory resumes: rows and records past that end are dropped and appending continues.
Zarr's local store writes every chunk and metadata file through a temp file and a rename.

The chunk index (``spacedex.data.integrity``) gets one line per episode, after its data and
before its record, listing the size and crc32 of every chunk file the episode wrote or
rewrote. Before appending, the chunk the episode will rewrite (the last, partial one) is
checked against its record, so damage there is refused rather than copied into a new chunk.
On re-opening, lines past the last complete episode are cut, and that chunk, which a killed
append may have rewritten, is decoded and recorded again before the rows past the end go.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from spacedex.data.integrity import (
    INDEX_ATTR,
    UNRECORDED,
    IndexAppender,
    check_chunks,
    rows_per_chunk,
    touched_states,
)
from spacedex.data.reader import one_line, settle_zarr_tasks, valid_episode_ends
from spacedex.data.schema import (
    EPISODE_ENDS,
    IMAGE_KEYS,
    SCHEMA_VERSION,
    ZARR_NAME,
    describe_robot,
    frame_spec,
    robot_layout,
    validate_episode_meta,
    validate_frames,
)
from spacedex.errors import InputError

LOCK_NAME = ".writer.lock"
_HELD: set[Path] = set()  # locks held by this process (the pid check cannot tell them apart)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class DatasetWriter:
    """Append-only writer; use as a context manager or call :meth:`close`.

    ``chunk_frames`` frames share one compressed chunk; image arrays are chunked per head view
    too, so a training sample decompresses only the view it uses. ``robot`` is the layout the
    columns follow (default: this build's ``robot_layout()``); appending to a dataset written at
    another image size, control rate or robot layout is refused.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        image_size: int,
        control_hz: float,
        chunk_frames: int = 8,
        compression_level: int = 3,
        robot: dict[str, Any] | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.robot = dict(robot) if robot is not None else robot_layout()
        self.directory.mkdir(parents=True, exist_ok=True)
        self.image_size = int(image_size)
        self.control_hz = float(control_hz)
        if self.image_size < 1 or self.control_hz <= 0 or chunk_frames < 1:
            raise InputError("image_size, control_hz and chunk_frames must be positive")
        self._lock = self._acquire_lock()
        try:
            self._open(chunk_frames, compression_level)
        except BaseException:
            self.close()
            raise

    # -- lifecycle ------------------------------------------------------------------------
    def _acquire_lock(self) -> Path:
        lock = (self.directory / LOCK_NAME).resolve()
        if lock in _HELD:
            raise InputError(f"{self.directory} already has an open writer; one writer at a time")
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                _HELD.add(lock)
                return lock
            except FileExistsError:
                try:
                    pid = int(lock.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _pid_alive(pid):
                    raise InputError(
                        f"{self.directory} is being written by process {pid}; one writer at a time"
                    ) from None
                lock.unlink(missing_ok=True)  # stale lock of a killed writer
        raise InputError(f"could not lock {lock}")

    def close(self) -> None:
        lock = getattr(self, "_lock", None)
        if lock is not None:
            lock.unlink(missing_ok=True)
            _HELD.discard(lock)
            self._lock = None

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self, chunk_frames: int, level: int) -> None:
        path = self.directory / ZARR_NAME
        spec = frame_spec(self.image_size)
        existing = zarr.open_group(str(path), mode="r+") if (path / "zarr.json").exists() else None
        # Without schema_version the creation itself was interrupted: start again.
        if existing is not None and "schema_version" in existing.attrs:
            root = existing
            attrs = dict(root.attrs)
            if attrs.get("schema_version") != SCHEMA_VERSION:
                raise InputError(
                    f"{path} has schema_version {attrs.get('schema_version')!r}; "
                    f"this writer writes {SCHEMA_VERSION}"
                )
            for key, mine in (("image_size", self.image_size), ("control_hz", self.control_hz)):
                if attrs.get(key) != mine:
                    raise InputError(
                        f"{path} was written with {key}={attrs.get(key)!r}; cannot append "
                        f"episodes with {key}={mine!r} (use {key}={attrs.get(key)!r} or a new "
                        "directory)"
                    )
            stored = attrs.get("robot")
            if stored != self.robot:
                raise InputError(
                    f"{path} was written for a robot with {describe_robot(stored)}; cannot append "
                    f"episodes for one with {describe_robot(self.robot)} (collect into a new "
                    "directory)"
                )
            self.root = root
            self._truncate_to_complete()
            if not attrs.get(INDEX_ATTR):  # a dataset from before the index: keep one from now
                root.attrs[INDEX_ATTR] = 1
            return
        root = zarr.open_group(str(path), mode="w")
        for name, (shape, dtype) in spec.items():
            chunks: tuple[int, ...] = (chunk_frames, *shape)
            if name in ("head_rgb", "head_mask"):
                chunks = (chunk_frames, 1, *shape[1:])
            elif name not in IMAGE_KEYS:
                chunks = (max(1024, chunk_frames), *shape)
            shuffle = "noshuffle" if dtype == np.uint8 else "shuffle"
            root.create_array(
                f"data/{name}",
                shape=(0, *shape),
                chunks=chunks,
                dtype=dtype,
                compressors=BloscCodec(cname="zstd", clevel=level, shuffle=shuffle),
            )
        # fill_value -1 marks an end whose chunk write was cut off after the resize.
        root.create_array(EPISODE_ENDS, shape=(0,), chunks=(4096,), dtype=np.int64, fill_value=-1)
        self._index = IndexAppender(path, 0)  # the file before the attribute that requires it
        # Root attrs last: a directory without them is an unfinished creation, redone on open.
        root.attrs.update(
            {
                "episodes": [],
                "image_size": self.image_size,
                "control_hz": self.control_hz,
                "robot": self.robot,
                "schema_version": SCHEMA_VERSION,
                INDEX_ATTR: 1,
            }
        )
        self.root = root
        self._ends = np.zeros(0, dtype=np.int64)

    def _truncate_to_complete(self) -> None:
        data = self.root["data"]
        arrays = {name: data[name] for name in frame_spec(self.image_size)}
        ends_arr = self.root[EPISODE_ENDS]
        min_len = min(a.shape[0] for a in arrays.values())
        ends = valid_episode_ends(ends_arr[:], min_len)
        n = int(ends[-1]) if len(ends) else 0
        path = self.directory / ZARR_NAME
        self._index = IndexAppender(path, len(ends))  # drops lines of uncommitted episodes
        if n:
            # A killed append may have rewritten the chunk holding the last committed rows:
            # check it (skipped where rewritten), decode it, and record what it holds now.
            last = (n - 1, n)
            check_chunks(path, arrays, ends, self._index.state, checksums=True, rows=last)
            for name, a in arrays.items():
                c0 = rows_per_chunk(a)
                start = (n - 1) // c0 * c0
                try:
                    a[start:n]
                except Exception as e:  # a library error: the chunk is damaged
                    settle_zarr_tasks()
                    raise InputError(
                        f"{path}: key 'data/{name}' rows {start}-{n} cannot be read "
                        f"({one_line(e)}); the dataset is damaged"
                    ) from e
            changed = {
                k: s
                for k, s in touched_states(path, arrays, *last).items()
                if self._index.state.get(k, UNRECORDED) != s
            }
            self._index.append(len(ends), changed)
        for a in arrays.values():
            if a.shape[0] != n:
                a.resize((n, *a.shape[1:]))
        if ends_arr.shape[0] != len(ends):
            ends_arr.resize((len(ends),))
        episodes = list(self.root.attrs.get("episodes", []))
        if len(episodes) != len(ends):
            self.root.attrs["episodes"] = episodes[: len(ends)]
        self._ends = ends

    # -- appending ------------------------------------------------------------------------
    @property
    def n_episodes(self) -> int:
        return len(self._ends)

    @property
    def n_frames(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    def add_episode(self, frames: dict[str, Any], meta: dict[str, Any]) -> int:
        """Validate and append one episode; returns its index. Arrays have T leading frames."""
        if self._lock is None:
            raise InputError("DatasetWriter is closed")
        frames = validate_frames(frames, self.image_size)
        meta = validate_episode_meta(meta)
        t = len(frames["action"])
        start = self.n_frames
        data = self.root["data"]
        path = self.directory / ZARR_NAME
        arrays = {name: data[name] for name in frames}
        if start:  # the chunk holding the last rows is read back and rewritten: is it sound?
            check_chunks(
                path, arrays, self._ends, self._index.state, checksums=True, rows=(start - 1, start)
            )
        for name, values in frames.items():
            arr = arrays[name]
            arr.resize((start + t, *arr.shape[1:]))
            arr[start : start + t] = values
        self._index.append(self.n_episodes + 1, touched_states(path, arrays, start, start + t))
        episodes = list(self.root.attrs["episodes"])[: self.n_episodes]
        self.root.attrs["episodes"] = [*episodes, meta]
        ends_arr = self.root[EPISODE_ENDS]
        e = self.n_episodes
        ends_arr.resize((e + 1,))
        ends_arr[e] = start + t  # the commit point
        self._ends = np.append(self._ends, start + t)
        return e
