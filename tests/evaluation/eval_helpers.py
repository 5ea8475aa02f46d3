"""Small, fast evaluation settings: a tiny randomly initialised SpaceDexPolicy (the real class)
at 32-48 px on the real simulator with the sim planner."""

from __future__ import annotations

from spacedex.agent import AgentConfig
from spacedex.evaluation.config import EvalConfig

TINY_POLICY = {
    "image_size": 28,
    "vision_width": 32,
    "vision_layers": 1,
    "vision_heads": 2,
    "mask_channels": 8,
    "d_model": 32,
    "xattn_heads": 2,
    "dit_layers": 1,
    "dit_heads": 2,
    "wrist_layers": 1,
    "num_inference_steps": 2,
    "n_action_steps": 8,
}


def tiny_eval_config(**kw) -> EvalConfig:
    base = dict(
        policy="random:cpu",
        policy_overrides=dict(TINY_POLICY),
        planner="cpu",
        seed_set="smoke-8",
        trials=2,
        image_size=32,
        max_steps=12,
        agent=AgentConfig(planner="cpu"),
        torch_threads=1,
    )
    return EvalConfig(**{**base, **kw})
