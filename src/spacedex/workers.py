"""Spawned worker pools whose processes never outlive the process that started them.

A spawned worker outlives a parent killed by SIGTERM or SIGKILL. Left alone, an orphaned
training worker went on for an hour writing into the run directory its rerun resumed from, and
orphaned evaluation and collection workers held both cores for their last jobs (2026-12-17).
Every pool here starts its workers with a watcher that exits them once the parent is gone.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from spacedex.errors import InputError

# More simulator processes than this many per core only thrash: each one holds a MuJoCo world
# and a policy, and they share the cores (a typo such as --workers 9999 would fork that many).
WORKERS_PER_CORE = 4


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, as a container or ``taskset`` sets)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def check_workers(n: int, flag: str = "--workers") -> int:
    """``n`` if it is a sane process count for this machine, else an InputError naming it."""
    cap = WORKERS_PER_CORE * usable_cores()
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= cap:
        raise InputError(
            f"{flag} {n!r}: expected an integer from 1 to {cap} ({WORKERS_PER_CORE} per core on "
            f"this machine's {usable_cores()} cores)"
        )
    return n


def exit_with_parent(parent: int, poll_s: float = 2.0) -> threading.Thread:
    """Exit this process once ``parent`` is no longer its parent (a daemon thread polls)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


def _start_worker(
    parent: int, poll_s: float, initializer: Callable[..., Any] | None, initargs: Sequence[Any]
) -> None:
    exit_with_parent(parent, poll_s)
    if initializer is not None:
        initializer(*initargs)


def _initargs(
    initializer: Callable[..., Any] | None, initargs: Sequence[Any], poll_s: float
) -> tuple:
    return (os.getpid(), poll_s, initializer, tuple(initargs))


def spawn_executor(
    workers: int,
    initializer: Callable[..., Any] | None = None,
    initargs: Sequence[Any] = (),
    poll_s: float = 2.0,
) -> ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes (``initializer`` runs in each)."""
    check_workers(workers, "workers")
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=_initargs(initializer, initargs, poll_s),
    )


def spawn_pool(workers: int, poll_s: float = 2.0) -> multiprocessing.pool.Pool:
    """A ``multiprocessing`` pool of ``workers`` spawned processes (``terminate`` kills them)."""
    check_workers(workers, "workers")
    return multiprocessing.get_context("spawn").Pool(
        workers, initializer=_start_worker, initargs=_initargs(None, (), poll_s)
    )
