"""VLM back-ends behind one interface; ``make_backend`` picks one by ``PlannerConfig.backend``."""

from __future__ import annotations

from spacedex.errors import SpaceDexError
from spacedex.perception.backends.base import PromptedVLM, Reply, VLMBackend
from spacedex.perception.backends.openai_chat import OpenAIChatVLM
from spacedex.perception.backends.sim import SimGroundedVLM
from spacedex.perception.config import PlannerConfig
from spacedex.perception.errors import BackendUnavailable
from spacedex.perception.redact import MAX_REASON_CHARS, safe


def make_backend(cfg: PlannerConfig) -> VLMBackend:
    if cfg.backend == "sim":
        return SimGroundedVLM(cfg)
    if cfg.backend == "openai":
        return OpenAIChatVLM(cfg)
    if cfg.backend == "transformers":
        try:
            from spacedex.perception.backends.qwen_transformers import QwenVLTransformersVLM

            return QwenVLTransformersVLM.from_pretrained(cfg)
        except SpaceDexError:  # a checkpoint that is not there says so itself
            raise
        except Exception as e:  # weights that do not load, no transformers: the back-end is down
            where = f"model {cfg.transformers_model!r} on {cfg.transformers_device}"
            detail = safe(f"could not load: {type(e).__name__}: {e}", MAX_REASON_CHARS)
            raise BackendUnavailable("transformers", where, detail) from e
    raise AssertionError(cfg.backend)  # PlannerConfig.validate rejects anything else


__all__ = ["OpenAIChatVLM", "PromptedVLM", "Reply", "SimGroundedVLM", "VLMBackend", "make_backend"]
