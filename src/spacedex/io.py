"""Atomic file writes: a crash mid-write never leaves a half-written file behind."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any


def _umask() -> int:
    """The process umask. os.umask can only read it by setting it, which races with other
    threads creating files; Linux's /proc reports it without changing it."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _new_file_mode(path: Path) -> int:
    """What a plain ``open(path, "w")`` would give: the old file's mode when it is replaced,
    else 0o666 less the umask. mkstemp's 0o600 would hide every output from the user's group
    (a shared cluster's results directory, a checkpoint a colleague loads)."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        return 0o666 & ~_umask()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = _new_file_mode(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, owned: Collection[str]) -> Iterator[Path]:
    """Yield an empty temporary directory beside ``path``; when the block finishes it replaces
    ``path``. If the block raises, the temporary directory is removed and ``path`` is left as it
    was.

    ``owned`` names every file the caller writes. An existing ``path`` is replaced only when it
    holds nothing else (checked before the block and again before the swap), so a directory of
    the user's, a training run or a parent folder is refused, never removed.
    """
    from spacedex.outputs import check_replaceable, check_writable

    path = Path(path)
    check_replaceable(path, owned)
    check_writable(path.parent, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        tmp.chmod(0o777 & ~_umask())  # mkdtemp's 0o700, as for files above
        yield tmp
        check_replaceable(path, owned)
        old = None
        if path.exists():
            # A fresh name: a leftover of an earlier swap is never the one removed.
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.old."))
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def append_jsonl(path: str | os.PathLike, record: dict) -> None:
    """Append one JSON line and fsync, so a killed job loses at most the line being written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """Read JSON lines, ignoring a truncated last line left by a kill."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def pin_settings(
    path: str | os.PathLike, settings: dict, keys=None, defaults: dict | None = None
) -> None:
    """Write ``settings`` to ``path`` on a job's first run; on a resume, refuse other values.

    ``keys`` limits the comparison (default: every key of ``settings``). A key the stored file
    lacks (a setting added after the job began) counts as its value in ``defaults``. The error
    names each differing key with its stored and asked value.
    """
    from spacedex.errors import InputError

    path = Path(path)
    if not path.is_file():
        atomic_write_json(path, settings)
        return
    try:
        stored = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"{path} cannot be read ({e}); delete it to start over") from e
    keys = list(settings) if keys is None else list(keys)
    stored = {**(defaults or {}), **stored}
    diff = {k: (stored.get(k), settings[k]) for k in keys if stored.get(k) != settings[k]}
    if diff:
        text = ", ".join(f"{k}: {a!r} stored, {b!r} asked" for k, (a, b) in diff.items())
        raise InputError(
            f"{path.parent} was written with other settings ({text}); resume with the stored "
            "values or use a new directory"
        )
