"""Stepping a scripted expert on an env and recording its demo: :func:`roll_expert` pairs each
observation with the command the expert gave for it (collection and DAgger's takeovers both
record demos this way), and :class:`ArmNoise` perturbs the executed command only (DART).
"""

from __future__ import annotations

import dataclasses
import traceback
from typing import Any

import numpy as np

FRAME_KEYS = ("head_rgb", "head_mask", "wrist_rgb", "tactile_raw", "tactile", "proprio")
NOISE_CORRELATION = 0.9  # per control step: the noise wanders over ~10 steps, like a drift


@dataclasses.dataclass
class ExpertRun:
    """What :func:`roll_expert` recorded: the frames the expert saw and its commands."""

    frames: dict[str, np.ndarray]
    info: dict[str, Any]  # the last step's info (a timeout's if no step ended the episode)
    steps: int
    error: str | None = None  # the expert's exception, one line; frames are then partial


def roll_expert(
    env,
    expert,
    obs: dict,
    max_steps: int | None = None,
    noise=None,
    stop_when_done=False,
    record=True,
) -> ExpertRun:
    """Reset ``expert`` on ``env`` and step it from ``obs`` until the episode ends, ``max_steps``
    or, with ``stop_when_done``, until the script gives up (phase ``done``). Each frame pairs
    an observation with the command the expert gave for it; ``noise`` perturbs the executed
    command only. Collection and DAgger's takeovers both record demos this way; ``record=False``
    keeps no frames (a real removal before the demo: on a lazy env, nothing is rendered)."""
    frames: dict[str, list] = {k: [] for k in (*FRAME_KEYS, "action", "timestamp")}
    dt = env.unwrapped.cfg.control_dt
    info: dict[str, Any] = {"is_success": False, "failure": "timeout"}
    step, error = 0, None
    try:
        expert.reset(env)
        while max_steps is None or step < max_steps:
            action = expert.act(obs)
            if stop_when_done and expert.phase == "done":
                break
            if record:
                for k in FRAME_KEYS:
                    frames[k].append(obs[k])
                frames["action"].append(action)
                frames["timestamp"].append(step * dt)
            obs, _r, term, trunc, info = env.step(action if noise is None else noise(action))
            step += 1
            if term or trunc:
                break
    except Exception as e:  # the script's failure is the caller's record, not a crash
        error = "".join(traceback.format_exception_only(type(e), e)).strip()
    return ExpertRun({k: np.asarray(v) for k, v in frames.items()}, info, step, error)


class ArmNoise:
    """Seeded AR(1) noise on the arm joints, stationary std ``sigma``; the hand is untouched."""

    def __init__(self, sigma: float, seed: int, n_arm: int) -> None:
        self.sigma, self.n_arm = sigma, n_arm
        self.rng = np.random.default_rng([seed, 0xDA27])  # not the recovery's stream
        self.value = self.rng.normal(0.0, sigma, n_arm)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        rho = NOISE_CORRELATION
        step = self.rng.normal(0.0, self.sigma * np.sqrt(1 - rho**2), self.n_arm)
        self.value = rho * self.value + step
        out = np.array(action, dtype=np.float64)
        out[: self.n_arm] += self.value
        return out
