"""The chunk index: a missing, short or altered chunk is refused by name, never read as zeros."""

from __future__ import annotations

import asyncio
import gc
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr
from data_helpers import episode_meta, killed_writer, synthetic_episode

from spacedex.data import DatasetReader, DatasetWriter, SequenceDataset, integrity
from spacedex.data import info as info_mod
from spacedex.data.integrity import INDEX_ATTR, INDEX_NAME, DatasetDamaged, chunk_keys, chunk_state
from spacedex.errors import InputError

# The fixture's 4 episodes span rows 0-12, 12-25, 25-39, 39-54. Image chunks hold 8 frames of
# one view; low-dim chunks hold 1024 frames, so one chunk holds every episode.
ACTION = "data/action/c/0/0"
RGB_EP1 = "data/head_rgb/c/2/1/0/0/0"  # rows 16-23 of the front view: episode 1 only


def _z(d):
    return d / "dataset.zarr"


def _drop_index(d) -> None:
    """Make the dataset look written before the chunk index existed."""
    (_z(d) / INDEX_NAME).unlink()
    root = zarr.open_group(str(_z(d)), mode="r+")
    attrs = dict(root.attrs)
    del attrs[INDEX_ATTR]
    root.attrs.put(attrs)


def _garble(path, offset: int = 16) -> None:
    """Flip every byte from ``offset`` on: the same size, another content."""
    data = bytearray(path.read_bytes())
    data[offset:] = bytes(b ^ 0x5A for b in data[offset:])
    path.write_bytes(bytes(data))


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "spacedex.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)


def _one_error_line(res: subprocess.CompletedProcess, prog: str) -> str:
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and "Task" not in res.stderr, res.stderr
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), res.stderr
    return lines[0]


def _index_matches_files(d) -> None:
    """Every committed chunk's record is what the file holds now."""
    r = DatasetReader(d)
    assert r.chunk_index is not None
    for name, a in r.arrays.items():
        for key, _, _ in chunk_keys(name, a, 0, r.n_frames):
            assert r.chunk_index[key] == chunk_state(_z(d) / key), key
    r.verify()


def test_every_chunk_is_recorded_once_per_episode(dataset_dir) -> None:
    lines = (_z(dataset_dir) / INDEX_NAME).read_text().splitlines()
    assert [json.loads(x)["n"] for x in lines] == [1, 2, 3, 4]
    r = DatasetReader(dataset_dir)
    # An episode's line lists the chunks holding its rows only: O(new chunks) per episode.
    s, e = r.episode_range(3)
    want = {k for name, a in r.arrays.items() for k, _, _ in chunk_keys(name, a, s, e)}
    assert set(json.loads(lines[3])["chunks"]) == want
    # An all-zero chunk is not stored by zarr; the index says so (null), so it is no damage.
    assert any(v is None for v in r.chunk_index.values())
    _index_matches_files(dataset_dir)
    assert info_mod.dataset_info(dataset_dir, verify=True)["chunk_index"] is True


def test_deleted_chunk_is_refused_on_open(dataset_dir) -> None:
    (_z(dataset_dir) / RGB_EP1).unlink()
    with pytest.raises(
        InputError, match=rf"chunk {RGB_EP1} \(episode 1, key 'data/head_rgb'\) is missing"
    ):
        DatasetReader(dataset_dir)


def test_deleted_action_chunk_refused_by_verify_and_training(dataset_dir, capsys) -> None:
    (_z(dataset_dir) / ACTION).unlink()
    assert info_mod.main([str(dataset_dir), "--verify"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert f"chunk {ACTION} (episodes 0-3, key 'data/action') is missing" in err[0]
    with pytest.raises(InputError, match=r"data/action/c/0/0 \(episodes 0-3, key 'data/action'\)"):
        SequenceDataset(dataset_dir, horizon=4)


def test_short_chunk_is_refused_on_open_one_line_no_traceback(dataset_dir) -> None:
    chunk = _z(dataset_dir) / RGB_EP1
    size = chunk.stat().st_size
    chunk.write_bytes(chunk.read_bytes()[:100])  # blosc would decode this from past its end
    with pytest.raises(InputError, match=rf"has 100 bytes; the index records {size}"):
        DatasetReader(dataset_dir)
    line = _one_error_line(
        _cli("dataset-info", str(dataset_dir), "--verify"), "spacedex dataset-info"
    )
    assert f"chunk {RGB_EP1} (episode 1, key 'data/head_rgb')" in line


def test_garbled_chunks_during_training_one_line_no_traceback(dataset_dir, tmp_path) -> None:
    # Same size, so open passes; decoding fails in several chunks at once, which zarr's
    # concurrent tasks used to report again, with tracebacks, at interpreter exit.
    for path in sorted((_z(dataset_dir) / "data" / "head_mask").rglob("*")):
        if path.is_file() and path.name != "zarr.json":
            _garble(path)
    res = _cli("train", "--data", str(dataset_dir), "--out", str(tmp_path / "run"),
               "--max-steps", "1", "--no-progress")  # fmt: skip
    assert "key 'data/head_mask' cannot be read" in _one_error_line(res, "spacedex train")
    _drop_index(dataset_dir)  # no checksums: verify gets as far as decoding
    res = _cli("dataset-info", str(dataset_dir), "--verify")
    assert "key 'data/head_mask'" in _one_error_line(res, "spacedex dataset-info")


def test_error_from_a_loader_worker_stays_one_line(dataset_dir) -> None:
    from torch.utils.data import DataLoader

    _garble(_z(dataset_dir) / RGB_EP1, offset=0)  # the header too: decoding fails
    ds = SequenceDataset(dataset_dir, horizon=4, view_rule="front")
    with pytest.raises(DatasetDamaged) as e:
        list(DataLoader(ds, batch_size=8, num_workers=1))
    assert "\n" not in str(e.value) and "Traceback" not in str(e.value)
    assert str(e.value).endswith("the dataset is corrupt") and "episode 1" in str(e.value)


def test_failed_read_leaves_no_zarr_task_behind(dataset_dir, monkeypatch) -> None:
    from zarr.codecs.blosc import BloscCodec
    from zarr.core import sync as zsync

    calls: list[int] = []

    def slow_failure(self, chunk_bytes, chunk_spec):
        calls.append(1)
        time.sleep(0.05 * len(calls))  # the first fails while the others still decode
        raise RuntimeError("error during blosc decompression: -1")

    monkeypatch.setattr(BloscCodec, "_decode_sync", slow_failure)
    r = DatasetReader(dataset_dir)
    loop = zsync.loop[0]
    unhandled: list[dict] = []
    loop.set_exception_handler(lambda _loop, context: unhandled.append(context))
    try:
        with pytest.raises(InputError, match=r"episode 0, key 'data/head_rgb'"):
            r.episode(0)
        assert len(calls) > 1

        async def others() -> int:
            return len(asyncio.all_tasks() - {asyncio.current_task()})

        # Nothing left running for interpreter exit to destroy, nothing failed unobserved.
        assert asyncio.run_coroutine_threadsafe(others(), loop).result(10) == 0
        gc.collect()
        assert unhandled == []
    finally:
        loop.set_exception_handler(None)


def test_altered_byte_same_size_is_caught_by_checksum(dataset_dir, capsys) -> None:
    chunk = _z(dataset_dir) / RGB_EP1
    data = bytearray(chunk.read_bytes())
    data[5000] ^= 0xFF  # inside the pixels of an uncompressed chunk: it still decodes
    chunk.write_bytes(bytes(data))
    r = DatasetReader(dataset_dir)
    r.episode(1)  # reads, wrongly: only the checksum can tell
    with pytest.raises(InputError, match=rf"{RGB_EP1} \(episode 1, key 'data/head_rgb'\).*altered"):
        r.verify()
    assert info_mod.main([str(dataset_dir), "--verify"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "checksum" in err[0] and "episode 1" in err[0]


def test_dataset_without_index_opens_and_checks_presence(dataset_dir) -> None:
    _drop_index(dataset_dir)
    r = DatasetReader(dataset_dir)
    assert r.chunk_index is None and r.n_episodes == 4
    r.verify()
    assert info_mod.dataset_info(dataset_dir, verify=True)["chunk_index"] is False
    # Absent mask chunks are legitimate here (all zero), so only other arrays are checked.
    (_z(dataset_dir) / "data/head_mask/c/0/0/0/0").unlink()
    DatasetReader(dataset_dir)
    (_z(dataset_dir) / ACTION).rename(_z(dataset_dir) / "action.bak")
    with pytest.raises(InputError, match=r"data/action/c/0/0 \(episodes 0-3, key 'data/action'\)"):
        DatasetReader(dataset_dir)
    (_z(dataset_dir) / "action.bak").rename(_z(dataset_dir) / ACTION)
    # A short chunk has no record to compare with: verify reads blosc's own size.
    chunk = _z(dataset_dir) / RGB_EP1
    chunk.write_bytes(chunk.read_bytes()[:100])
    with pytest.raises(InputError, match=rf"{RGB_EP1} .*blosc header says"):
        DatasetReader(dataset_dir).verify()


def test_appending_to_a_dataset_without_index_starts_one(dataset_dir) -> None:
    _drop_index(dataset_dir)
    with DatasetWriter(dataset_dir, image_size=32, control_hz=20.0) as w:
        w.add_episode(synthetic_episode(5, 32, seed=9), episode_meta(9))
    r = DatasetReader(dataset_dir)
    assert r.n_episodes == 5 and r.chunk_index is not None
    assert ACTION in r.chunk_index  # rewritten by the new episode, so recorded
    assert "data/head_rgb/c/0/0/0/0/0" not in r.chunk_index  # older chunks stay unrecorded
    r.verify()


def test_missing_index_or_episode_ends_chunk_is_damage(dataset_dir) -> None:
    (_z(dataset_dir) / INDEX_NAME).rename(_z(dataset_dir) / "index.bak")
    with pytest.raises(InputError, match="chunk index meta/chunk_index.jsonl is missing"):
        DatasetReader(dataset_dir)
    (_z(dataset_dir) / "index.bak").rename(_z(dataset_dir) / INDEX_NAME)
    (_z(dataset_dir) / "meta/episode_ends/c/0").unlink()  # every end reads as -1
    with pytest.raises(InputError, match="4 episode records but key 'meta/episode_ends'"):
        DatasetReader(dataset_dir)


def test_torn_last_line_is_ignored_and_cut_an_unreadable_one_refused(dataset_dir) -> None:
    index = _z(dataset_dir) / INDEX_NAME
    good = index.read_bytes()
    index.write_bytes(good + b'{"n":5,"chunks":{"data/act')  # a kill inside the write
    DatasetReader(dataset_dir).verify()
    DatasetWriter(dataset_dir, image_size=32, control_hz=20.0).close()
    assert index.read_bytes() == good
    index.write_bytes(good.replace(b'{"n":2', b'{"n":2 garbage', 1))
    with pytest.raises(InputError, match="line 2 of the chunk index .* is unreadable"):
        DatasetReader(dataset_dir)


def test_writer_refuses_to_rewrite_a_damaged_chunk(dataset_dir) -> None:
    # The partial chunk the next episode reads back and rewrites: damage there would be
    # copied into a chunk with a fresh, matching record.
    with DatasetWriter(dataset_dir, image_size=32, control_hz=20.0) as w:
        _garble(_z(dataset_dir) / ACTION)
        with pytest.raises(InputError, match=rf"{ACTION} .*altered"):
            w.add_episode(synthetic_episode(5, 32, seed=9), episode_meta(9))
    assert DatasetReader(dataset_dir).arrays["action"].shape[0] == 54  # nothing written
    with pytest.raises(InputError, match=rf"{ACTION} .*altered"):
        DatasetWriter(dataset_dir, image_size=32, control_hz=20.0)  # nor on the next open


class _Killed(BaseException):
    """Stands in for a kill: escapes add_episode like SIGKILL would stop it."""


def _kill_at(monkeypatch, point: str) -> None:
    if point == "data":  # some arrays rewritten, the index not yet
        orig = zarr.Array.__setitem__

        def setitem(self, key, value):
            orig(self, key, value)
            if self.path.endswith("data/proprio"):
                raise _Killed

        monkeypatch.setattr(zarr.Array, "__setitem__", setitem)
    elif point == "index":  # the index line appended, the episode record not yet
        orig_append = integrity.IndexAppender.append

        def append(self, n, chunks):
            orig_append(self, n, chunks)
            if n == 5:  # the new episode's line, not the check-up when the writer opens
                raise _Killed

        monkeypatch.setattr(integrity.IndexAppender, "append", append)
    else:  # "record": the record written, the commit point not reached
        orig_resize = zarr.Array.resize

        def resize(self, shape):
            if self.path.endswith("meta/episode_ends"):
                raise _Killed
            orig_resize(self, shape)

        monkeypatch.setattr(zarr.Array, "resize", resize)


@pytest.mark.parametrize("point", ["data", "index", "record"])
def test_resume_after_kill_mid_episode_keeps_index_consistent(
    dataset_dir, monkeypatch, point
) -> None:
    with monkeypatch.context() as m:
        _kill_at(m, point)
        with (
            pytest.raises(_Killed),
            DatasetWriter(dataset_dir, image_size=32, control_hz=20.0) as w,
        ):
            w.add_episode(synthetic_episode(9, 32, seed=7), episode_meta(7))
    # The half-written episode is invisible and no damage, even though it rewrote chunks.
    r = DatasetReader(dataset_dir)
    assert r.n_episodes == 4
    r.verify()
    # A writer that opens and closes (a resumed collection with nothing left to do) cuts
    # the rows past the end and records the rewritten chunk as it now is.
    DatasetWriter(dataset_dir, image_size=32, control_hz=20.0).close()
    _index_matches_files(dataset_dir)
    with DatasetWriter(dataset_dir, image_size=32, control_hz=20.0) as w:
        assert w.n_episodes == 4
        w.add_episode(synthetic_episode(5, 32, seed=9), episode_meta(9))
    _index_matches_files(dataset_dir)
    r = DatasetReader(dataset_dir)
    assert r.n_episodes == 5 and r.n_frames == 59
    assert np.array_equal(r.episode(4)["action"], synthetic_episode(5, 32, seed=9)["action"])
    lines = (_z(dataset_dir) / INDEX_NAME).read_text().splitlines()
    assert max(json.loads(x)["n"] for x in lines) == 5  # the killed episode's line is gone


@pytest.mark.parametrize("kill_at", ["data/head_rgb", "data/timestamp"])
def test_sigkill_mid_episode_then_resume(tmp_path, kill_at) -> None:
    proc = mp.get_context("spawn").Process(target=killed_writer, args=(str(tmp_path), kill_at))
    proc.start()
    proc.join(60)
    assert proc.exitcode == -signal.SIGKILL
    DatasetReader(tmp_path).verify()  # one episode; the rewritten chunks are not damage
    with DatasetWriter(tmp_path, image_size=32, control_hz=20.0) as w:
        assert w.n_episodes == 1
        w.add_episode(synthetic_episode(4, 32, seed=5), episode_meta(5))
    _index_matches_files(tmp_path)
