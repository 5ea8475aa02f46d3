"""The chunk index: presence, byte size and crc32 of every chunk file the writer stores.

Zarr reads a missing chunk as its fill value (zeros), and numcodecs' blosc decodes a truncated
uncompressed chunk from memory past its end, so neither damage shows up as an error. The
writer therefore appends one JSON line per episode to ``dataset.zarr/meta/chunk_index.jsonl``:
``{"n": E, "chunks": {key: [size, crc32] | null}}`` for every chunk file that episode wrote or
rewrote (``null``: zarr stored nothing because the chunk is all fill value). A line holds once
``meta/episode_ends`` has ``E`` valid ends, so it is written before that commit point, and
lines of uncommitted episodes are ignored by readers and cut off by the next writer. Appending
costs O(new chunks); reading folds the lines in order (the latest state of a key wins).

Datasets written before the index (no root attribute ``chunk_index``) fall back to a presence
check derived from each array's shape and chunk grid, skipping the arrays whose chunks can
legitimately be all zero and so absent (masks, tactile).
"""

from __future__ import annotations

import itertools
import json
import os
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.errors import InputError

INDEX_NAME = "meta/chunk_index.jsonl"
INDEX_ATTR = "chunk_index"  # root attribute: this dataset keeps an index, so it must exist
# Arrays whose chunks may be all zero (no target in view, no contact), which zarr does not store.
MAY_BE_EMPTY = frozenset({"head_mask", "tactile_raw", "tactile"})

State = list[int] | None  # [size, crc32], or None for a chunk zarr did not store
UNRECORDED = "unrecorded"  # a chunk the index does not list (written before the index)


class DatasetDamaged(InputError):
    """A damaged chunk. PyTorch's DataLoader re-raises a worker's error as
    ``type(e)(its own text + the worker's traceback)``; that text is cut back to the original
    message here, so the command still prints one line."""

    def __init__(self, message: str) -> None:
        if message.startswith("Caught ") and "Traceback" in message:
            message = message.rstrip().splitlines()[-1].split(": ", 1)[-1]
        super().__init__(message)


def chunk_state(path: Path) -> State:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    return [len(data), zlib.crc32(data)]


def _grid(a: Any) -> tuple[int, ...]:
    """Shape of one stored file: the shard when sharded, else the chunk (the metadata's grid)."""
    return tuple(a.metadata.chunk_grid.chunk_shape)


def rows_per_chunk(a: Any) -> int:
    return _grid(a)[0]


def _encoder(a: Any) -> Any:
    """The array's chunk key encoding: a plain join where zarr's own encoder says it is v3's
    default ("c/0/0"), since calling that encoder per chunk is a third of a check's cost."""
    enc = a.metadata.encode_chunk_key
    zero = (0,) * a.ndim
    if enc(zero) == "c/" + "/".join("0" * a.ndim) and enc((1, *zero[1:])).startswith("c/1"):
        return lambda coords: "c/" + "/".join(map(str, coords))
    return enc


def chunk_keys(name: str, a: Any, lo: int, hi: int) -> list[tuple[str, int, int]]:
    """(store key, first row, end row) of every chunk file of ``data/name`` holding rows
    [lo, hi); the key follows the array's own chunk key encoding (``data/action/c/0/0``)."""
    if hi <= lo:
        return []
    grid = _grid(a)
    c0 = grid[0]
    others = list(
        itertools.product(*(range(-(-s // c)) for s, c in zip(a.shape[1:], grid[1:], strict=True)))
    )
    enc = _encoder(a)
    return [
        (f"data/{name}/{enc((j, *rest))}", j * c0, (j + 1) * c0)
        for j in range(lo // c0, (hi - 1) // c0 + 1)
        for rest in others
    ]


def _parse(raw: bytes) -> list[tuple[int, int, dict[str, State]]]:
    """(end offset, n, chunks) of each complete line; a torn last line (a kill) is left out."""
    out, offset = [], 0
    lines = raw.split(b"\n")
    for k, line in enumerate(lines[:-1]):  # the part after the last newline is torn or empty
        offset += len(line) + 1
        try:
            rec = json.loads(line)
            out.append((offset, int(rec["n"]), dict(rec["chunks"])))
        except (ValueError, KeyError, TypeError):
            raise InputError(
                f"line {k + 1} of the chunk index {INDEX_NAME} is unreadable; the dataset's "
                "chunks cannot be checked"
            ) from None
    return out


def read_index(zarr_path: Path, attrs: dict[str, Any], n_episodes: int) -> dict[str, State] | None:
    """Latest state of every indexed chunk of the first ``n_episodes`` episodes; None for a
    dataset without an index (written before it existed)."""
    path = zarr_path / INDEX_NAME
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        if attrs.get(INDEX_ATTR):
            raise InputError(
                f"{zarr_path}: the chunk index {INDEX_NAME} is missing; the dataset is damaged"
            ) from None
        return None
    try:
        lines = _parse(raw)
    except InputError as e:
        raise InputError(f"{zarr_path}: {e}") from None
    state: dict[str, State] = {}
    for _, n, chunks in lines:
        if n <= n_episodes:
            state.update(chunks)
    return state


class IndexAppender:
    """The writer's side: cut uncommitted lines on open, append one line per episode."""

    def __init__(self, zarr_path: Path, n_episodes: int) -> None:
        self.path = zarr_path / INDEX_NAME
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            raw = b""
        keep, self.state = 0, {}
        try:
            for offset, n, chunks in _parse(raw):
                if n > n_episodes:  # lines are in commit order: the rest is uncommitted too
                    break
                keep = offset
                self.state.update(chunks)
        except InputError as e:
            raise InputError(f"{zarr_path}: {e}") from None
        if keep < len(raw):
            os.truncate(self.path, keep)
        elif not raw:
            self.path.touch()

    def append(self, n: int, chunks: dict[str, State]) -> None:
        if not chunks:
            return
        line = json.dumps({"n": n, "chunks": chunks}, separators=(",", ":")) + "\n"
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, line.encode())  # one write: a kill leaves at most a torn last line
        finally:
            os.close(fd)
        self.state.update(chunks)


def _episodes(ends: np.ndarray, lo: int, hi: int) -> str:
    first = int(np.searchsorted(ends, lo, side="right"))
    last = int(np.searchsorted(ends, min(hi, int(ends[-1])) - 1, side="right"))
    return f"episode {first}" if first == last else f"episodes {first}-{last}"


def _blosc_size(head: bytes) -> int | None:
    """Compressed size a blosc frame's header claims (bytes 12-15), or None if not one."""
    return struct.unpack_from("<I", head, 12)[0] if len(head) >= 16 else None


def _content_problem(data: bytes, want: State | str, blosc: bool) -> str | None:
    if want != UNRECORDED and zlib.crc32(data) != want[1]:
        return "does not match its checksum in the index (altered)"
    claimed = _blosc_size(data) if blosc else None
    if claimed is not None and claimed != len(data):
        return f"has {len(data)} bytes; its blosc header says {claimed} (truncated or garbled)"
    return None


def check_chunks(
    zarr_path: Path,
    arrays: dict[str, Any],
    ends: np.ndarray,
    index: dict[str, State] | None,
    checksums: bool = False,
    rows: tuple[int, int] | None = None,
) -> None:
    """Refuse a missing, resized or (with ``checksums``) altered chunk holding committed rows.

    Without ``checksums`` this costs one stat per chunk file. ``rows`` limits the check to
    the chunks holding those rows (the writer checks the chunk it is about to rewrite).
    """
    n = int(ends[-1]) if len(ends) else 0
    lo, hi = rows if rows is not None else (0, n)
    problems: list[tuple[str, int, int, str, str]] = []
    for name, a in arrays.items():
        blosc = type(a.metadata.codecs[-1]).__name__ == "BloscCodec"
        for key, c_lo, c_hi in chunk_keys(name, a, lo, hi):
            # A chunk that an unfinished append has rewritten (rows past the last end exist)
            # may differ from its record: not damage, the next writer records it again.
            pending = c_lo < n < c_hi and a.shape[0] > n
            want = index.get(key, UNRECORDED) if index is not None else UNRECORDED
            path = f"{zarr_path}/{key}"  # a str: Path objects cost more than the stat here
            try:
                size = os.stat(path).st_size
            except FileNotFoundError:
                size = None
            what = None
            if size is None:
                absent_ok = want is None or (want == UNRECORDED and name in MAY_BE_EMPTY)
                what = None if absent_ok else "is missing"
            elif pending:
                pass
            elif want is None:
                what = f"exists ({size} bytes) where the index records no stored chunk"
            elif want != UNRECORDED and size != want[0]:
                what = f"has {size} bytes; the index records {want[0]}"
            elif checksums:
                what = _content_problem(Path(path).read_bytes(), want, blosc)
            if what is not None:
                problems.append((key, c_lo, c_hi, name, what))  # worded only if reported
    if problems:
        key, c_lo, c_hi, name, what = min(problems, key=lambda p: p[1])  # the first episode
        more = f" (and {len(problems) - 1} more damaged chunks)" if len(problems) > 1 else ""
        where = f"{_episodes(ends, c_lo, c_hi)}, key 'data/{name}'"
        raise DatasetDamaged(
            f"{zarr_path}: chunk {key} ({where}) {what}{more}; the dataset is damaged"
        )


def touched_states(zarr_path: Path, arrays: dict[str, Any], lo: int, hi: int) -> dict[str, State]:
    """Current state of every chunk file holding rows [lo, hi) (what an append wrote)."""
    return {
        key: chunk_state(zarr_path / key)
        for name, a in arrays.items()
        for key, _, _ in chunk_keys(name, a, lo, hi)
    }
