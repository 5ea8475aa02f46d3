"""Output directories: claimed by one command, written by one job at a time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "data"))
sys.path.insert(0, str(Path(__file__).parent / "evaluation"))

from spacedex.cli import main
from spacedex.errors import InputError
from spacedex.outputs import LOCK, MARKER, claim_directory, exclusive, owner

HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.pwrite(fd, b"`spacedex eval` (pid %d)" % os.getpid(), 0)
print("held", flush=True)
time.sleep(60)
"""


@pytest.fixture
def held(tmp_path):
    """``tmp_path/out`` claimed by ``eval`` and locked by another live process."""
    out = claim_directory(tmp_path / "out", "eval")
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(out / LOCK)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "held"
    yield out, proc
    proc.kill()
    proc.wait()


def test_a_second_job_into_a_locked_directory_is_refused_and_a_killed_holder_frees_it(held):
    out, proc = held
    busy = rf"being written by `spacedex eval` \(pid {proc.pid}\)"
    with pytest.raises(InputError, match=busy), exclusive(out, "eval"):
        pass
    proc.kill()
    proc.wait()
    with exclusive(out, "eval"):  # the kernel dropped the dead holder's lock: no stale lock
        assert str(os.getpid()) in (out / LOCK).read_text()


@pytest.mark.parametrize(
    ("command", "legacy"),
    [
        ("eval", "--policy expert --seed-set smoke-8 --trials 1 --no-progress"),
        ("train", "--data {data} --no-progress --max-steps 1"),
        ("collect", "--episodes 1 --no-progress"),
        ("dagger", "--policy expert --seeds 0:1 --no-progress"),
    ],
)
def test_eval_train_collect_dagger_take_the_one_writer_lock(
    held, tmp_path, capsys, command, legacy
):
    from data_helpers import write_synthetic_dataset
    from eval_helpers import TINY_POLICY

    from spacedex.policy import make_policy

    out, _ = held
    (out / MARKER).write_text(json.dumps({"written_by": command}))
    data = write_synthetic_dataset(tmp_path / "data", n_episodes=1, length=8)
    argv = [command, *legacy.format(data=data).split(), "--out", str(out)]
    if command == "dagger":  # dagger relabels a trained policy's rollouts, not the expert's
        ckpt = make_policy("cpu", **TINY_POLICY).save_pretrained(tmp_path / "ckpt")
        argv[argv.index("expert")] = str(ckpt)
    before = sorted(p.name for p in out.iterdir())
    t0 = time.perf_counter()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "being written by `spacedex eval`" in err[0], err
    assert sorted(p.name for p in out.iterdir()) == before
    assert time.perf_counter() - t0 < 30  # refused up front, not after the work


def test_claim_marks_a_new_directory_and_adopts_a_legacy_one(tmp_path):
    new = claim_directory(tmp_path / "a" / "b", "render")
    assert owner(new) == "render"
    legacy = tmp_path / "old_eval"
    legacy.mkdir()
    (legacy / "trials.jsonl").write_text("")
    claim_directory(legacy, "eval", legacy=("trials.jsonl",))
    assert owner(legacy) == "eval"
    with pytest.raises(InputError, match="output of `spacedex eval`"):
        claim_directory(legacy, "collect")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert owner(claim_directory(empty, "plan")) == "plan"
