"""Exceptions raised at SpaceDex's boundaries, each naming the bad input and what was expected."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any


class SpaceDexError(Exception):
    """Base class for every error SpaceDex raises on purpose."""


class ConfigError(SpaceDexError, ValueError):
    """A configuration value, key or preset is invalid."""


class InputError(SpaceDexError, ValueError):
    """An argument passed at runtime (action, option, file) is invalid."""


def describe_os_error(e: OSError) -> str:
    """One line for a failed file operation: what failed, on which path."""
    what = e.strerror or type(e).__name__
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    return f"{what}: {' -> '.join(paths)}" if paths else f"{what} ({e})"


def run_job(
    prog: str, work: Callable[[], Any], interrupted: str = "re-run the same command to resume"
) -> tuple[int, Any]:
    """(exit code, result) of a command's ``work``: 0 and its result; 2 after printing a
    SpaceDexError; 130 after Ctrl-C, saying how to resume (``interrupted``)."""
    try:
        return 0, work()
    except SpaceDexError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2, None
    except OSError as e:
        print(f"{prog}: error: {describe_os_error(e)}", file=sys.stderr)
        return 2, None
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; {interrupted}", file=sys.stderr)
        return 130, None


def run_json_job(prog: str, work: Callable[[], Any]) -> int:
    """``run_job`` for a command whose result is its summary: printed as one JSON line on
    success; the exit code."""
    import json

    rc, summary = run_job(prog, work)
    if not rc:
        print(json.dumps(summary))
    return rc
