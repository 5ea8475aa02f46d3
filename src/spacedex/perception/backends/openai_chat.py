"""Any OpenAI-compatible chat endpoint: how Qwen2.5-VL is served by vLLM (or SGLang, LMDeploy).

The image goes as a base64 PNG data URL at the size the model will see, so the reply's
absolute-pixel ``bbox_2d`` is in that image's frame. The API key is read from the environment
variable the config names, sent only in the Authorization header, and never logged or printed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from spacedex.perception.backends.base import PromptedVLM, Reply
from spacedex.perception.config import PlannerConfig
from spacedex.perception.imaging import png_data_url


class OpenAIChatVLM(PromptedVLM):
    name = "openai"

    def __init__(self, cfg: PlannerConfig, client: object | None = None) -> None:
        super().__init__(cfg)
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
