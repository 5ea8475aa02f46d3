"""Any OpenAI-compatible chat endpoint: how Qwen2.5-VL is served by vLLM (or SGLang, LMDeploy).

The image goes as a base64 PNG data URL at the size the model will see, so the reply's
absolute-pixel ``bbox_2d`` is in that image's frame. The API key is read from the environment
variable the config names, sent only in the Authorization header, and never logged or printed;
its value is also scrubbed from every reply and error text stored (``redact``).
"""

from __future__ import annotations

import contextlib
import importlib
import os
from collections.abc import Sequence

import numpy as np

from spacedex.perception.backends.base import PromptedVLM, Reply
from spacedex.perception.config import PlannerConfig
from spacedex.perception.imaging import png_data_url
from spacedex.perception.redact import register_secret_env

# An endpoint that answers these statuses is not serving this model: wrong URL, path or model
# (404), a key it refuses (401, 403), or a server error (5xx). 400/422/429 are one request's.
OUTAGE_STATUSES = (401, 403, 404)


def _transport_errors() -> tuple[type[BaseException], ...]:
    # The client wraps these itself; a custom client may not. openai >= 3 vendors httpx as httpx2.
    out = []
    for mod in ("httpx2", "httpx"):
        with contextlib.suppress(ImportError, AttributeError):
            out.append(importlib.import_module(mod).TransportError)
    return tuple(out)


class OpenAIChatVLM(PromptedVLM):
    name = "openai"

    def __init__(self, cfg: PlannerConfig, client: object | None = None) -> None:
        super().__init__(cfg)
        register_secret_env(cfg.openai_api_key_env)
        if client is None:
            from openai import OpenAI

            # vLLM started without --api-key accepts any key; the client insists on one.
            key = os.environ.get(cfg.openai_api_key_env) or "EMPTY"
            # Retries and timeouts are the planner's (per view, bounded); the client's are off.
            client = OpenAI(
                base_url=cfg.openai_base_url, api_key=key, timeout=cfg.timeout_s, max_retries=0
            )
        self._client = client

    def __repr__(self) -> str:
        return (
            f"OpenAIChatVLM(base_url={self.cfg.openai_base_url!r}, model={self.cfg.openai_model!r},"
            f" api_key=<redacted, from ${self.cfg.openai_api_key_env}>)"
        )

    def describe(self) -> str:
        return f"{self.cfg.openai_base_url}, model {self.cfg.openai_model!r}"

    def is_outage(self, exc: BaseException) -> bool:
        import openai

        if isinstance(exc, openai.APIConnectionError):  # refused, DNS, reset, timed out
            return True
        if isinstance(exc, openai.APIStatusError):
            return exc.status_code in OUTAGE_STATUSES or exc.status_code >= 500
        return isinstance(exc, _transport_errors()) or super().is_outage(exc)

    def complete(
        self,
        view: str,
        image: np.ndarray,
        instruction: str,
        scene_objects: Sequence[str] | None,
    ) -> Reply:
        sent, system, user = self.prepare(image, instruction, scene_objects)
        messages = [
            {"role": "system", "content": system},
            {
                "role": "user",
                "content": [
                    {"type": "image_url", "image_url": {"url": png_data_url(sent)}},
                    {"type": "text", "text": user},
                ],
            },
        ]
        resp = self._client.chat.completions.create(  # type: ignore[attr-defined]
            model=self.cfg.openai_model,
            messages=messages,
            temperature=self.cfg.temperature,
            max_tokens=self.cfg.max_new_tokens,
        )
        if not resp.choices or resp.choices[0].message.content is None:
            raise ValueError(f"endpoint {self.cfg.openai_base_url} returned no message content")
        return Reply(resp.choices[0].message.content, (sent.shape[1], sent.shape[0]))
