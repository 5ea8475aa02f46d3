"""No pickle on any load path: a planted pickle in a resume location is refused or ignored and
never runs; the training state round-trips exactly through safetensors + JSON; and no source
file in the repository reaches for an unpickling loader."""

from __future__ import annotations

import ast
import json
import pathlib
import pickle
import random
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from test_train import TINY

from spacedex.errors import InputError
from spacedex.policy import training_state as ts
from spacedex.policy.state import StatePolicyConfig, train_state_policy
from spacedex.train import build_config, train

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from data_helpers import write_synthetic_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


class _Touch:
    """Unpickling this creates ``path``: the marker that code ran."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def __reduce__(self):
        return (pathlib.Path.touch, (self.path,))


def _plant(path: Path, marker: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps({"state": _Touch(marker)}))


def test_the_payload_is_live(tmp_path) -> None:
    # Proof that the planted files below would run code if anything unpickled them. The
    # loader is looked up by name so that the repository scan below stays strict.
    marker = tmp_path / "ran"
    _plant(tmp_path / "p", marker)
    getattr(pickle, "loads")((tmp_path / "p").read_bytes())  # noqa: B009
    assert marker.exists()


# -- spacedex train: OUT/state -----------------------------------------------------------------
@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    from spacedex.config import parse_overrides

    root = tmp_path_factory.mktemp("nopickle")
    data = write_synthetic_dataset(root / "ds", n_episodes=3, length=10)
    cfg = build_config("cpu", parse_overrides([*TINY, "ema=true"]), max_steps=3)
    train(cfg, data, root / "run", progress=False)
    return cfg, data, root / "run"


def test_every_file_of_a_train_state_refuses_a_planted_pickle(base_run, tmp_path) -> None:
    cfg, data, out = base_run
    names = sorted(p.name for p in (out / "state" / "step_0000003").iterdir())
    assert {"model.safetensors", "optimizer.safetensors", "scheduler.json", "ema.safetensors",
            "rng_0.safetensors"} == set(names)  # fmt: skip
    clean = tmp_path / "clean"
    shutil.copytree(out, clean)
    train(cfg, data, clean, progress=False)  # the copy itself resumes
    marker = tmp_path / "ran"
    for i, name in enumerate([*(f"step_0000003/{n}" for n in names), "latest.json"]):
        run = tmp_path / f"run{i}"  # a name the error cannot match by accident
        shutil.copytree(out, run)
        _plant(run / "state" / name, marker)
        with pytest.raises(InputError, match=re.escape(Path(name).name)):
            train(cfg, data, run, progress=False)
        assert not marker.exists(), name


def test_a_state_of_the_old_pickle_layout_is_refused_unopened(base_run, tmp_path) -> None:
    cfg, data, out = base_run
    run = tmp_path / "old"
    shutil.copytree(out, run)
    state = run / "state" / "step_0000003"
    for p in state.iterdir():
        if p.name != "model.safetensors":  # Accelerate wrote that one as safetensors too
            p.unlink()
    marker = tmp_path / "ran"
    for name in (
        "optimizer.bin",
        "scheduler.bin",
        "random_states_0.pkl",
        "custom_checkpoint_0.pkl",
    ):
        _plant(state / name, marker)
    with pytest.raises(InputError, match="pickle-format training state") as e:
        train(cfg, data, run, progress=False)
    assert "\n" not in str(e.value) and "init_from=" in str(e.value)
    assert not marker.exists()


# -- spacedex train-state: the resume file and the array cache ---------------------------------
def test_train_state_ignores_a_planted_cache_and_refuses_a_planted_resume(demos, tmp_path) -> None:
    kw = dict(steps=2, batch_size=8, cfg=StatePolicyConfig(hidden=8, layers=1),
              include_failures=True, progress=False)  # fmt: skip
    marker = tmp_path / "ran"
    work = tmp_path / ".a.train-state"
    _plant(work / "arrays.pt", marker)  # an older version's cache: never read
    _plant(work / "arrays.safetensors", marker)  # not safetensors: rebuilt
    assert train_state_policy(demos, tmp_path / "a", **kw)["frames"] > 0
    assert not marker.exists()
    for name, match in (
        ("resume.safetensors", "resume.safetensors"),
        ("resume.pt", "pickle-format"),
    ):
        out = tmp_path / ("b" if name == "resume.pt" else "c")
        _plant(out.with_name(f".{out.name}.train-state") / name, marker)
        with pytest.raises(InputError, match=match):
            train_state_policy(demos, out, **kw)
        assert not marker.exists() and not out.exists()


# -- training_state round trip -------------------------------------------------------------------
def _objects(width: int = 4, seed: int = 0):
    from diffusers.optimization import get_cosine_schedule_with_warmup
    from diffusers.training_utils import EMAModel

    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(3, width), torch.nn.Linear(width, 2))
    params = list(model.parameters())
    opt = torch.optim.AdamW(params, lr=1e-3)
    sched = get_cosine_schedule_with_warmup(opt, 2, 10)
    ema = EMAModel(params, decay=0.999, use_ema_warmup=True, power=0.75)
    return model, opt, sched, ema, torch.amp.GradScaler("cpu")


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return a == b


def test_training_state_round_trips_exactly(tmp_path) -> None:
    model, opt, sched, ema, scaler = _objects()
    for _ in range(3):
        model(torch.randn(5, 3)).pow(2).sum().backward()
        opt.step()
        sched.step()
        opt.zero_grad()
        ema.step(model.parameters())
    d = tmp_path / "step_0000003"
    ts.save_training_state(d, model, opt, sched, ema, scaler)
    ts.save_rng_state(d, 0)
    after_save = (torch.rand(4), np.random.rand(3), random.random())
    fresh = _objects(seed=1)
    ts.load_training_state(d, *fresh)
    after_load = (torch.rand(4), np.random.rand(3), random.random())
    assert torch.equal(after_save[0], after_load[0]) and after_save[2] == after_load[2]
    assert np.array_equal(after_save[1], after_load[1])
    for a, b in zip((model, opt, sched, ema, scaler), fresh, strict=True):
        assert _same(a.state_dict(), b.state_dict()), type(a).__name__
    assert isinstance(fresh[1].state_dict()["state"][0]["step"], torch.Tensor)  # AdamW's step
    assert fresh[1].param_groups[0]["betas"] == (0.9, 0.999)


def test_bad_or_missing_training_state_files_are_named(tmp_path) -> None:
    model, opt, sched, ema, scaler = _objects()
    d = tmp_path / "s"
    ts.save_training_state(d, model, opt, sched, ema, scaler)
    ts.save_rng_state(d, 0)
    with pytest.raises(
        InputError, match=r"model\.safetensors: weights\['0.weight'\].*shape \(4, 3\)"
    ):
        ts.load_training_state(d, *_objects(width=5))
    with pytest.raises(InputError, match=r"rng_1\.safetensors is missing.*as many processes"):
        ts.load_training_state(d, *_objects(), rank=1)
    ts.save_tree(d / ts.SCHEDULER, {**sched.state_dict(), "extra": 1})
    with pytest.raises(InputError, match=r"scheduler\.json: state has the wrong keys.*'extra'"):
        ts.load_training_state(d, *_objects())
    (d / ts.OPTIMIZER).write_bytes((d / ts.OPTIMIZER).read_bytes()[:40])  # truncated
    with pytest.raises(InputError, match=r"optimizer\.safetensors cannot be read.*damaged"):
        ts.load_training_state(d, *_objects())
    (d / ts.OPTIMIZER).unlink()
    with pytest.raises(InputError, match=r"optimizer\.safetensors is missing"):
        ts.load_training_state(d, *_objects())
    for bad in ({"$eval": "1"}, {"$tensor": "nowhere"}):
        (d / "x.json").write_text(json.dumps({"format": ts.FORMAT, "version": 1, "state": bad}))
        with pytest.raises(InputError, match=r"x\.json"):
            ts.load_tree(d / "x.json")


def test_the_pointer_is_checked(tmp_path) -> None:
    p = tmp_path / "latest.json"
    p.write_text('{"step": 3, "dir": "../../elsewhere"}')
    with pytest.raises(InputError, match="not a state directory name"):
        ts.read_pointer(p)
    p.write_text('{"step": 3, "dir": "step_0000003"}')
    assert ts.read_pointer(p) == (3, "step_0000003")


# -- the repository ------------------------------------------------------------------------------
_PK = "pick" + "le"  # pieces, so that this file does not match its own patterns
EVERYWHERE = {
    "weights_only=" + "False": re.compile(r"weights_only" + r"\s*=\s*False"),
    _PK + ".load": re.compile(r"\b" + _PK + r"\s*\.\s*(loads?|Unpickler)\b"),
    "allow_" + _PK + "=True": re.compile(r"allow_" + _PK + r"\s*=\s*True"),
    "di" + "ll": re.compile(r"\b" + "di" + r"ll\b"),
}
# Accelerate's checkpointing pickles: forbidden in the package.
IN_SRC = {
    "accelerator " + "save/load state": re.compile(r"\.\s*(save|load)" + r"_state\s*\("),
    "register_for" + "_checkpointing": re.compile("register_for" + "_checkpointing"),
}


def _torch_loads_without_weights_only(source: str) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(source)):
        f = node.func if isinstance(node, ast.Call) else None
        if (
            isinstance(f, ast.Attribute)
            and f.attr == "load"
            and getattr(f.value, "id", "") == "torch"
        ):
            kw = {k.arg: k.value for k in node.keywords}
            flag = kw.get("weights_only")
            if not (isinstance(flag, ast.Constant) and flag.value is True):
                lines.append(node.lineno)
    return lines


def test_no_source_file_loads_pickle() -> None:
    found = []
    files = [p for d in ("src", "benchmarks", "tools", "tests") for p in (ROOT / d).rglob("*.py")]
    assert Path(__file__).resolve() in files and len(files) > 50
    for path in files:
        rel = path.relative_to(ROOT)
        text = path.read_text(encoding="utf-8")
        patterns = {**EVERYWHERE, **(IN_SRC if rel.parts[0] == "src" else {})}
        for no, line in enumerate(text.splitlines(), 1):
            found += [f"{rel}:{no}: {name}: {line.strip()}" for name, rx in patterns.items()
                      if rx.search(line)]  # fmt: skip
        found += [f"{rel}:{no}: torch.load without weights_only=True"
                  for no in _torch_loads_without_weights_only(text)]  # fmt: skip
    assert not found, "pickle on a load path:\n" + "\n".join(found)
