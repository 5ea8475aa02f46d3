"""Two-process CPU training through ``accelerate launch`` (DDP over gloo), with a resume."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
from policy_helpers import make_obs
from test_train import TINY

from spacedex.io import read_jsonl
from spacedex.policy import load_policy

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from data_helpers import write_synthetic_dataset  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(data_dir: Path, out: Path, max_steps: int) -> subprocess.CompletedProcess:
    # `accelerate launch --cpu --num_processes 2` starts ONE process in accelerate 1.x (it wants
    # mpirun for several CPU processes); the torchrun path with ACCELERATE_USE_CPU starts two.
    cmd = [
        sys.executable,
        "-m",
        "accelerate.commands.launch",
        "--multi_gpu",
        "--num_processes=2",
        "--num_machines=1",
        "--mixed_precision=no",
        "--dynamo_backend=no",
        f"--main_process_port={_free_port()}",
        "-m",
        "spacedex.train",
        "--preset=cpu",
        f"--data={data_dir}",
        f"--out={out}",
        f"--max-steps={max_steps}",
        "--no-progress",
        "--set",
        *[a for a in TINY if not a.startswith(("batch_size", "num_threads"))],
        "batch_size=4",
        "num_threads=1",
        "checkpoint_every=4",
        "lr=1e-4",  # the warm-up check below expects this peak after its 2 steps
    ]
    env = {**os.environ, "ACCELERATE_USE_CPU": "true", "OMP_NUM_THREADS": "1"}
    env.pop("CUDA_VISIBLE_DEVICES", None)
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, f"launch failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res


def test_two_process_cpu_training_and_resume(tmp_path) -> None:
    # 33 windows, global batch 2 x 4 = 8: 4 steps per epoch.
    data_dir = write_synthetic_dataset(tmp_path / "ds", n_episodes=3, length=10)
    out = tmp_path / "run"
    res = _launch(data_dir, out, max_steps=6)
    summaries = [json.loads(x) for x in res.stdout.splitlines() if x.startswith("{")]
    assert len(summaries) == 1 and summaries[0]["step"] == 6  # printed by rank 0 only
    state = out / "state" / "step_0000006"
    # One RNG state per process proves two processes ran.
    assert {"rng_0.safetensors", "rng_1.safetensors"} <= {p.name for p in state.iterdir()}
    assert json.loads((out / "state" / "latest.json").read_text())["step"] == 6
    assert (out / "checkpoints" / "step_0000004").is_dir() and (out / "latest").is_dir()
    log = read_jsonl(out / "train_log.jsonl")
    assert [r["step"] for r in log] == list(range(1, 7))  # one line per step, main process only
    assert [r["epoch"] for r in log] == [0, 0, 0, 0, 1, 1]
    assert abs(log[1]["lr"] - 1e-4) < 1e-9  # warm-up of 2 steps counted in optimizer steps

    _launch(data_dir, out, max_steps=9)  # resume in two processes
    log = read_jsonl(out / "train_log.jsonl")
    assert [r["step"] for r in log] == list(range(1, 10))
    assert json.loads((out / "state" / "latest.json").read_text())["step"] == 9
    assert all(np.isfinite(r["loss"]) for r in log)
    policy = load_policy(out)
    a = policy.predict_chunk(make_obs(policy.cfg), seed=0)
    assert a.shape == (policy.cfg.horizon, 22) and np.isfinite(a).all()
