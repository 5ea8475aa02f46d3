"""Spawned worker pools exit when the process that started them is killed."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

CHILD = """
import os, sys, time
from spacedex.workers import spawn_executor, spawn_pool

def work(path):
    open(path, "w").write(str(os.getpid()))
    time.sleep(60)

if __name__ == "__main__":
    kind, path = sys.argv[1], sys.argv[2]
    if kind == "executor":
        spawn_executor(1, poll_s=0.05).submit(work, path)
    else:
        spawn_pool(1, poll_s=0.05).apply_async(work, (path,))
    time.sleep(60)
"""


def _running(pid: int) -> bool:
    """Gone, or a zombie nobody reaps, is not running."""
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.parametrize("kind", ["executor", "pool"])
def test_a_worker_exits_when_its_parent_is_killed(tmp_path, kind):
    script, pid_file = tmp_path / "child.py", tmp_path / "worker.pid"
    script.write_text(CHILD)
    child = subprocess.Popen([sys.executable, str(script), kind, str(pid_file)])
    try:
        deadline = time.monotonic() + 60
        while not pid_file.is_file() or not pid_file.read_text():
            assert time.monotonic() < deadline and child.poll() is None, "no worker started"
            time.sleep(0.05)
        worker = int(pid_file.read_text())
        assert _running(worker)
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
        deadline = time.monotonic() + 10
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(worker), "the orphaned worker kept running"
    finally:
        child.kill()
