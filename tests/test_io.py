"""Atomic writes: all or nothing, and the permissions a plain write would give."""

import os
import stat

import pytest

from spacedex.errors import InputError
from spacedex.io import atomic_directory, atomic_write_bytes, atomic_write_json, read_jsonl


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_a_new_file_gets_the_umask_mode_not_mkstemps_private_one(tmp_path, umask_022):
    out = atomic_write_json(tmp_path / "a" / "report.json", {"ok": 1})
    assert _mode(out) == 0o644
    assert not [p for p in out.parent.iterdir() if p.name != "report.json"]  # no temp left


def test_a_replaced_file_keeps_its_mode(tmp_path, umask_022):
    path = tmp_path / "run.sh"
    path.write_text("old")
    path.chmod(0o750)
    atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new"
    assert _mode(path) == 0o750


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "keep.json"
    path.write_text("old")
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # type: ignore[arg-type]
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.json"]


def test_atomic_directory_gets_the_umask_mode_and_replaces_the_old_one(tmp_path, umask_022):
    target = tmp_path / "ckpt"
    target.mkdir()
    (target / "config.json").write_text("x")
    with atomic_directory(target, owned={"config.json", "model.safetensors"}) as tmp:
        (tmp / "model.safetensors").write_bytes(b"w")
    assert _mode(target) == 0o755
    assert sorted(p.name for p in target.iterdir()) == ["model.safetensors"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_atomic_directory_leaves_the_old_one_when_the_block_raises(tmp_path):
    target = tmp_path / "ckpt"
    target.mkdir()
    (target / "good").write_text("x")
    with pytest.raises(RuntimeError), atomic_directory(target, owned={"good", "half"}) as tmp:
        (tmp / "half").write_text("y")
        raise RuntimeError("killed")
    assert sorted(p.name for p in target.iterdir()) == ["good"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_read_jsonl_skips_a_truncated_last_line(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"a": 1}\n{"a": 2}\n{"a": ')
    assert read_jsonl(path) == [{"a": 1}, {"a": 2}]


@pytest.mark.parametrize("content", ["user_notes.txt", "train_log.jsonl"])
def test_atomic_directory_refuses_a_directory_holding_files_it_does_not_write(tmp_path, content):
    target = tmp_path / "run"
    target.mkdir()
    (target / content).write_text("precious")
    with (
        pytest.raises(InputError, match=f"did not write \\({content}\\)"),
        atomic_directory(target, owned={"config.json", "model.safetensors"}) as tmp,
    ):
        (tmp / "config.json").write_text("{}")
    assert (target / content).read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_atomic_directory_refuses_a_file_and_a_file_added_during_the_block(tmp_path):
    file = tmp_path / "out"
    file.write_text("a file")
    with (
        pytest.raises(InputError, match="is an existing file"),
        atomic_directory(file, owned={"config.json"}),
    ):
        pass
    assert file.read_text() == "a file"
    target = tmp_path / "ckpt"
    target.mkdir()
    with (
        pytest.raises(InputError, match="notes"),
        atomic_directory(target, owned={"config.json"}) as tmp,
    ):
        (tmp / "config.json").write_text("{}")
        (target / "notes").write_text("written meanwhile")
    assert (target / "notes").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt", "out"]
