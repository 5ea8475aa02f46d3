"""VLM back-ends behind one interface; ``make_backend`` picks one by ``PlannerConfig.backend``."""

from __future__ import annotations

from spacedex.perception.backends.base import PromptedVLM, Reply, VLMBackend
from spacedex.perception.backends.openai_chat import OpenAIChatVLM
from spacedex.perception.backends.sim import SimGroundedVLM
from spacedex.perception.config import PlannerConfig


def make_backend(cfg: PlannerConfig) -> VLMBackend:
    if cfg.backend == "sim":
        return SimGroundedVLM(cfg)
    if cfg.backend == "openai":
        return OpenAIChatVLM(cfg)
    if cfg.backend == "transformers":
        from spacedex.perception.backends.qwen_transformers import QwenVLTransformersVLM

        return QwenVLTransformersVLM.from_pretrained(cfg)
    raise AssertionError(cfg.backend)  # PlannerConfig.validate rejects anything else


__all__ = ["OpenAIChatVLM", "PromptedVLM", "Reply", "SimGroundedVLM", "VLMBackend", "make_backend"]
