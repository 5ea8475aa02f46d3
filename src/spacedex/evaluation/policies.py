"""Turn a ``--policy`` argument into a controller the agent can run.

* ``expert`` -- the scripted expert (``spacedex.expert.expert.ScriptedExpert``; privileged: it reads the
  simulator through ``reset(env)``);
* a directory -- a trained checkpoint (``save_pretrained`` dir or a training run's OUT, which
  resolves to ``OUT/latest``), e.g. the full SpaceDex model, an ablation or the
  DexGraspVLA-style baseline: they differ only in their saved config;
* ``random:PRESET`` -- a *randomly initialised* SpaceDexPolicy of a policy preset (``random:cpu``)
  with normalisation statistics from the robot's joint limits. It is a real policy producing
  valid chunks, for smoke tests and timing; its success rate measures nothing about learning.

``overrides`` are PolicyConfig fields (e.g. ``num_inference_steps=8``); for a checkpoint only
run-time fields may change.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from spacedex.errors import InputError

RANDOM_PREFIX = "random:"


def describe_policy(spec: str) -> str:
    """A short, stable method name for tables: the checkpoint's directory name or the spec."""
    if spec == "expert" or spec.startswith(RANDOM_PREFIX):
        return spec
    p = Path(spec)
    return p.parent.name if p.name == "latest" else p.name


def load_eval_policy(spec: str, overrides: dict[str, Any] | None = None, env: Any = None) -> Any:
    overrides = dict(overrides or {})
    if spec == "expert":
        try:
            from spacedex.expert.expert import ScriptedExpert
        except ImportError as e:
            raise InputError(
                "--policy expert needs spacedex.expert.ScriptedExpert, which this checkout "
                f"does not have ({e})"
            ) from e
        return ScriptedExpert(**overrides) if overrides else ScriptedExpert()
    if spec.startswith(RANDOM_PREFIX):
        import torch

        from spacedex.policy import make_policy

        preset = spec[len(RANDOM_PREFIX) :]
        torch.manual_seed(int(overrides.pop("init_seed", 0)))
        policy = make_policy(preset, **overrides)
        if env is None:
            raise InputError("random policies need the env for their joint-limit statistics")
        policy.set_normalization(joint_limit_stats(env, policy.cfg))
        return policy.eval()
    path = Path(spec)
    if not path.exists():
        raise InputError(
            f"--policy {spec!r} is neither 'expert', 'random:PRESET' nor an existing checkpoint "
            "directory"
        )
    from spacedex.policy import load_policy

    return load_policy(path, **overrides)


def joint_limit_stats(env: Any, cfg: Any) -> dict[str, Any]:
    """Min/max/mean/std statistics spanning the actuator ranges and the tactile range."""
    import torch

    u = getattr(env, "unwrapped", env)
    lo = np.asarray(u.world.robot.ctrl_low, np.float32)
    hi = np.asarray(u.world.robot.ctrl_high, np.float32)
    t_hi = np.full(cfg.tactile_dim, float(np.sqrt(3) * u.cfg.tactile_saturation_n), np.float32)
    out: dict[str, Any] = {}
    for key, a, b in (
        ("action", lo, hi),
        ("proprio", lo, hi),
        ("tactile", np.zeros_like(t_hi), t_hi),
    ):
        out[f"{key}.min"], out[f"{key}.max"] = torch.from_numpy(a), torch.from_numpy(b)
        out[f"{key}.mean"] = torch.from_numpy((a + b) / 2)
        out[f"{key}.std"] = torch.from_numpy(np.maximum((b - a) / 4, 1e-3))
    return out
