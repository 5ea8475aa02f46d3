"""Output directories a command owns: it never writes into, or replaces, what it did not create.

Every command that takes ``--out`` claims it first (:func:`claim_directory`): a path that is a
file, or a directory of someone else's files, is refused with one line before any work starts.
A directory a command made carries a small marker naming the command, so a rerun resumes into
it and another command cannot overwrite it. Long jobs also hold :func:`exclusive`, one writer
per directory, so two ``eval`` or ``train`` runs started into the same ``--out`` cannot
interleave their records.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import tempfile
from collections.abc import Callable, Collection, Iterator
from pathlib import Path

from spacedex.errors import InputError

MARKER = ".spacedex-output.json"
LOCK = ".spacedex.lock"
_HELD: dict[Path, str] = {}  # directories this process holds the lock of -> command


def owner(path: str | os.PathLike) -> str | None:
    """The command whose marker ``path`` carries, or None."""
    try:
        data = json.loads((Path(path) / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data.get("written_by") if isinstance(data, dict) else None


def check_writable(path: str | os.PathLike, what: str = "--out") -> None:
    """Refuse ``path`` when it, or the nearest folder above it that exists, cannot take a new
    file. A probe file rather than ``os.access``: it also sees read-only mounts and ACLs."""
    path = Path(path)
    probe_in = path
    while not probe_in.exists():
        if probe_in.parent == probe_in:
            break
        probe_in = probe_in.parent
    if not probe_in.is_dir():
        raise InputError(f"{what} {path}: {probe_in} is a file, not a directory")
    try:
        fd, name = tempfile.mkstemp(dir=probe_in, prefix=".spacedex-probe.")
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise InputError(f"{what} {path}: cannot write in {probe_in} ({reason})") from None
    os.close(fd)
    os.unlink(name)


def claim_directory(path: str | os.PathLike, command: str, legacy: Collection[str] = ()) -> Path:
    """Make ``path`` the output directory of ``spacedex COMMAND``, or refuse it.

    Accepted: a path that does not exist yet, an empty directory, a directory this command's
    marker names, and one without a marker that holds one of ``legacy`` (the files by which an
    output of this command written before markers existed is recognised). Refused, with one
    line: a file, a directory another command wrote, any other non-empty directory, and a
    place that cannot be written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(
            f"--out {path} is an existing file; expected a directory (new, empty, or one that "
            f"`spacedex {command}` wrote)"
        )
    found = owner(path) if path.is_dir() else None
    if found is not None and found != command:
        raise InputError(
            f"--out {path} holds the output of `spacedex {found}`; `spacedex {command}` writes "
            "only into a new directory, an empty one, or its own"
        )
    if found is None and path.is_dir():
        entries = sorted(p.name for p in path.iterdir())
        if entries and not any((path / name).exists() for name in legacy):
            shown = ", ".join(entries[:4]) + (", ..." if len(entries) > 4 else "")
            raise InputError(
                f"--out {path} already holds files that `spacedex {command}` did not write "
                f"({shown}); give a new or empty directory"
            )
    check_writable(path)
    path.mkdir(parents=True, exist_ok=True)
    if found is None:
        from spacedex.io import atomic_write_json

        atomic_write_json(path / MARKER, {"written_by": command})
    return path


@contextlib.contextmanager
def exclusive(path: str | os.PathLike, command: str) -> Iterator[Path]:
    """Hold the one-writer lock of directory ``path`` for the block.

    ``flock`` on a lock file: the kernel drops it when the holder dies, however it dies, so a
    killed run never leaves a stale lock for its resume to clear. The lock file stays.
    """
    path = Path(path)
    key = path.resolve()
    if key in _HELD:
        raise InputError(
            f"{path} is already being written by `spacedex {_HELD[key]}` in this process"
        )
    fd = os.open(path / LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            raise InputError(
                f"{path} is being written by {holder}; one writer at a time (wait for it, or "
                "pick another --out)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"`spacedex {command}` (pid {os.getpid()})".encode(), 0)
        _HELD[key] = command
        try:
            yield path
        finally:
            del _HELD[key]
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def output_directory(
    path: str | os.PathLike, command: str, legacy: Collection[str] = ()
) -> Iterator[Path]:
    """:func:`claim_directory` then :func:`exclusive`: what a resumable job does first."""
    with exclusive(claim_directory(path, command, legacy), command) as p:
        yield p


def check_replaceable(path: str | os.PathLike, names: Collection[str]) -> None:
    """Refuse to replace ``path`` unless it is absent, empty, or a directory that holds only
    ``names`` (what the writer itself puts there): replacing removes the old directory whole."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise InputError(f"{path} is an existing file; refusing to replace it with a directory")
    extra = sorted(p.name for p in path.iterdir() if p.name not in names)
    if extra:
        shown = ", ".join(extra[:4]) + (", ..." if len(extra) > 4 else "")
        raise InputError(
            f"{path} exists and holds files this command did not write ({shown}); refusing to "
            "replace it (give a new or empty directory)"
        )


def check_output_file(path: str | os.PathLike, what: str, ours: Callable[[Path], bool]) -> Path:
    """Refuse ``path`` as a command's output file when it is a directory, an existing file that
    ``ours`` does not recognise as this command's own kind (replacing that would lose it), or a
    place that cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} {path} is a directory; expected a file path")
    if path.exists() and not ours(path):
        raise InputError(
            f"{what} {path} is an existing file this command did not write; refusing to "
            "replace it (give a new path)"
        )
    check_writable(path.parent, f"{what} {path}")
    return path
