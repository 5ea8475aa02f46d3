from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from data_helpers import write_synthetic_dataset  # noqa: E402
from policy_helpers import PLAIN_SETS, make_obs  # noqa: E402

from spacedex.errors import ConfigError  # noqa: E402
from spacedex.io import read_jsonl  # noqa: E402
from spacedex.policy import load_policy  # noqa: E402
from spacedex.provenance import read_provenance  # noqa: E402
from spacedex.train import (  # noqa: E402
    TrainConfig,
    build_config,
    logged_loss,
    logged_rate,
    main,
    train,
)

TINY = [
    "policy.image_size=28",
    "policy.vision_width=32",
    "policy.vision_layers=1",
    "policy.vision_heads=2",
    "policy.mask_channels=8",
    "policy.d_model=32",
    "policy.xattn_heads=2",
    "policy.dit_layers=2",
    "policy.dit_heads=2",
    "policy.wrist_layers=1",
    "policy.horizon=8",
    "policy.n_action_steps=4",
    "policy.num_inference_steps=4",
    "warmup_steps=2",
    "batch_size=8",
    "log_every=1",
    "checkpoint_every=5",
    "num_threads=2",
    *PLAIN_SETS,
]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("train") / "ds", n_episodes=3, length=10)


def test_loss_decreases(tmp_path, data_dir) -> None:
    from spacedex.config import parse_overrides

    cfg = build_config("cpu", parse_overrides([*TINY, "lr=3e-3"]), max_steps=40)
    train(cfg, data_dir, tmp_path / "run", progress=False)
    log = read_jsonl(tmp_path / "run" / "train_log.jsonl")
    losses = [r["loss"] for r in log]
    assert len(losses) == 40
    assert np.mean(losses[-8:]) < 0.75 * np.mean(losses[:8])


def test_a_run_killed_before_its_first_state_restarts_its_log(tmp_path, data_dir) -> None:
    from spacedex.config import parse_overrides

    cfg = build_config("cpu", parse_overrides(TINY), max_steps=3)
    out = tmp_path / "run"
    train(cfg, data_dir, out, progress=False)
    shutil.rmtree(out / "state")  # as if killed after step 3's log line, before any state
    train(cfg, data_dir, out, progress=False)
    assert [r["step"] for r in read_jsonl(out / "train_log.jsonl")] == [1, 2, 3]


def test_cli_resume_continues_step_count(tmp_path, data_dir) -> None:
    out = tmp_path / "run"
    args = [
        "train",
        "--preset",
        "cpu",
        "--data",
        str(data_dir),
        "--out",
        str(out),
        "--no-progress",
        "--set",
        *TINY,
    ]
    assert main([*args, "--max-steps", "7"]) == 0
    assert json.loads((out / "state" / "latest.json").read_text())["step"] == 7
    assert (out / "checkpoints" / "step_0000005").is_dir() and (out / "latest").is_dir()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train"]["policy"]["d_model"] == 32 and cfg["train"]["max_steps"] == 7
    # Simulate a kill after step 9's log line but before its state: the line is dropped on resume.
    with open(out / "train_log.jsonl", "a") as f:
        f.write(json.dumps({"step": 9, "loss": 1.0}) + "\n")
    assert main([*args, "--max-steps", "12"]) == 0
    steps = [r["step"] for r in read_jsonl(out / "train_log.jsonl")]
    assert steps == list(range(1, 13))
    assert json.loads((out / "state" / "latest.json").read_text())["step"] == 12
    assert [r["processes"] for r in read_provenance(out)] == [1, 1]  # the start and the resume
    assert sorted(p.name for p in (out / "state").iterdir()) == ["latest.json", "step_0000012"]
    policy = load_policy(out)
    a = policy.predict_chunk(make_obs(policy.cfg), seed=0)
    assert a.shape == (8, 22) and np.isfinite(a).all()
    # A different config in the same --out is refused with a clear message.
    assert main([*args, "--set", "lr=0.5"]) == 2
    with pytest.raises(ConfigError, match="train.lr"):
        train(build_config("cpu", {"lr": 0.5, "policy.d_model": 32}, None), data_dir, out)


def test_interrupted_run_resumes_exactly(tmp_path, data_dir, monkeypatch) -> None:
    import spacedex.train as train_mod
    from spacedex.config import parse_overrides

    cfg = build_config("cpu", parse_overrides([*TINY, "checkpoint_every=100"]), max_steps=6)
    train(cfg, data_dir, tmp_path / "a", progress=False)

    real_append = train_mod.append_jsonl

    def append_then_interrupt(path, record):
        real_append(path, record)
        if record["step"] == 3:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the run

    monkeypatch.setattr(train_mod, "append_jsonl", append_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, data_dir, tmp_path / "b", progress=False)
    assert json.loads((tmp_path / "b" / "state" / "latest.json").read_text())["step"] == 3
    monkeypatch.setattr(train_mod, "append_jsonl", real_append)
    train(cfg, data_dir, tmp_path / "b", progress=False)

    la = read_jsonl(tmp_path / "a" / "train_log.jsonl")
    lb = read_jsonl(tmp_path / "b" / "train_log.jsonl")
    assert [r["step"] for r in lb] == [1, 2, 3, 4, 5, 6]
    assert np.allclose([r["loss"] for r in la], [r["loss"] for r in lb], rtol=1e-5)
    pa, pb = load_policy(tmp_path / "a"), load_policy(tmp_path / "b")
    for (n, x), (_, y) in zip(pa.state_dict().items(), pb.state_dict().items(), strict=True):
        assert torch.allclose(x, y, atol=1e-6), n


def test_ema_checkpoint(tmp_path, data_dir) -> None:
    from spacedex.config import parse_overrides

    cfg = build_config("cpu", parse_overrides([*TINY, "ema=true"]), max_steps=3)
    train(cfg, data_dir, tmp_path / "e", progress=False)
    assert load_policy(tmp_path / "e").cfg.d_model == 32


def test_logged_loss_averages_the_diffusion_term_of_the_last_lines(tmp_path) -> None:
    assert logged_loss(tmp_path) is None and logged_rate(tmp_path) is None
    lines = [
        {"step": 50 * (i + 1), "loss_main": m, "loss": 3 * m, "samples_per_s": r}
        for i, (m, r) in enumerate([(9.0, 10.0), (1.0, 40.0), (2.0, 30.0), (3.0, 20.0)])
    ]
    (tmp_path / "train_log.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    # Only loss_main (the auxiliary arm/hand terms are not in every variant), last 3 lines.
    assert logged_loss(tmp_path, last=3) == pytest.approx(2.0)
    assert logged_rate(tmp_path) == pytest.approx(25.0)


def test_train_config_strict() -> None:
    with pytest.raises(ConfigError, match="unknown key"):
        TrainConfig().override(learning_rate=1.0)
    with pytest.raises(ConfigError, match="mixed_precision"):
        TrainConfig(mixed_precision="fp8")
    assert main(["--preset", "nope", "--data", "x", "--out", "y"]) == 2


def test_ema_with_frozen_backbone(tmp_path, data_dir) -> None:
    """EMA covers the trainable parameters only; frozen backbone weights stay as built."""
    from spacedex.config import parse_overrides
    from spacedex.policy import SpaceDexPolicy

    over = [*TINY, "ema=true", "policy.freeze_backbone=true"]
    cfg = build_config("cpu", parse_overrides(over), max_steps=2)
    train(cfg, data_dir, tmp_path / "f", progress=False)
    torch.manual_seed(cfg.seed)
    init = SpaceDexPolicy(cfg.policy).obs_encoder.vision.head_backbone.state_dict()
    got = load_policy(tmp_path / "f").obs_encoder.vision.head_backbone.state_dict()
    for k, v in init.items():
        assert torch.equal(v, got[k]), k


def test_init_from_starts_from_a_checkpoint(tmp_path, data_dir) -> None:
    from spacedex.config import parse_overrides
    from spacedex.errors import InputError

    plain = TINY
    first = build_config("cpu", parse_overrides(plain), max_steps=3)
    train(first, data_dir, tmp_path / "a", progress=False)
    # lr 0: the new run's one step changes nothing, so its weights are the source's.
    over = [*plain, "lr=0", f"init_from={tmp_path / 'a' / 'latest'}"]
    train(build_config("cpu", parse_overrides(over), max_steps=1), data_dir, tmp_path / "b",
          progress=False)  # fmt: skip
    a, b = load_policy(tmp_path / "a").state_dict(), load_policy(tmp_path / "b").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # A run that adds the geometry token keeps every shared tensor and starts that one fresh.
    added = [
        *TINY,
        "policy.mask_geometry_token=true",
        "lr=0",
        f"init_from={tmp_path / 'a' / 'latest'}",
    ]
    train(build_config("cpu", parse_overrides(added), max_steps=1), data_dir, tmp_path / "e",
          progress=False)  # fmt: skip
    e = load_policy(tmp_path / "e").state_dict()
    assert set(e) - set(a) and all(
        k.startswith("obs_encoder.geometry_proj.") for k in set(e) - set(a)
    )
    assert all(torch.equal(a[k], e[k]) for k in a)
    with pytest.raises(InputError, match="tensors this policy lacks"):
        dropped = [*plain, f"init_from={tmp_path / 'e' / 'latest'}"]
        train(build_config("cpu", parse_overrides(dropped), max_steps=1), data_dir,
              tmp_path / "f", progress=False)  # fmt: skip
    wider = [*TINY, "policy.d_model=48", f"init_from={tmp_path / 'a' / 'latest'}"]
    with pytest.raises(InputError, match="another architecture"):
        train(build_config("cpu", parse_overrides(wider), max_steps=1), data_dir, tmp_path / "c",
              progress=False)  # fmt: skip
    with pytest.raises(InputError, match="no such checkpoint"):
        missing = [*TINY, f"init_from={tmp_path / 'nope'}"]
        train(build_config("cpu", parse_overrides(missing), max_steps=1), data_dir,
              tmp_path / "d", progress=False)  # fmt: skip
