"""Qwen2.5-VL run in-process with transformers (an optional path; vLLM is the fast one).

Inputs are built from the checkpoint's tokenizer and image processor directly rather than
``AutoProcessor``: for one image that is the same token layout (one ``<|image_pad|>`` per merged
patch) and it also works where the video processor cannot load (no torchvision). The bbox frame
is the size the image processor resized to, read back from ``image_grid_thw``.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from spacedex.errors import InputError
from spacedex.perception.backends.base import PromptedVLM, Reply
from spacedex.perception.config import PlannerConfig
from spacedex.perception.errors import BackendUnavailable
from spacedex.perception.redact import MAX_REASON_CHARS, safe

IMAGE_PAD = "<|image_pad|>"


def resolve_checkpoint(name_or_path: str, allow_download: bool, what: str) -> Path:
    """A local directory for a checkpoint: the path itself, or the hub id's cached snapshot.

    Nothing is fetched unless ``allow_download``; a missing checkpoint is an error that says how
    to get it, not a stack trace from inside the hub client.
    """
    path = Path(name_or_path).expanduser()
    if path.is_dir():
        return path
    if path.is_absolute() or name_or_path.startswith((".", "~")) or name_or_path.count("/") != 1:
        raise InputError(
            f"{what}={name_or_path!r} is not a directory; expected a checkpoint directory or hub id"
        )
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(name_or_path, local_files_only=not allow_download))
    except Exception as e:  # the hub client raises several types for "not there"
        raise InputError(
            f"{what}={name_or_path!r} is neither a local directory nor in the Hugging Face cache "
            f"({type(e).__name__}); download it first (`hf download {name_or_path}`) and pass "
            "its directory, or set allow_download=true"
        ) from e


def _chat_template(path: Path, tokenizer: Any) -> str:
    # Multimodal checkpoints keep the template beside the processor, not always in the tokenizer.
    jinja, js = path / "chat_template.jinja", path / "chat_template.json"
    if jinja.is_file():
        return jinja.read_text(encoding="utf-8")
    if js.is_file():
        return json.loads(js.read_text(encoding="utf-8"))["chat_template"]
    if getattr(tokenizer, "chat_template", None):
        return tokenizer.chat_template
    raise InputError(f"checkpoint {path} has no chat template (chat_template.jinja/.json)")


class QwenVLTransformersVLM(PromptedVLM):
    name = "transformers"

    def __init__(
        self,
        cfg: PlannerConfig,
        model: Any,
        tokenizer: Any,
        image_processor: Any,
        chat_template: str | None = None,
    ) -> None:
        super().__init__(cfg)
        self.model, self.tokenizer, self.image_processor = model, tokenizer, image_processor
        self.chat_template = chat_template or tokenizer.chat_template
        if IMAGE_PAD not in tokenizer.get_vocab():
            raise InputError(
                f"tokenizer has no {IMAGE_PAD} token; is this a Qwen2.5-VL checkpoint?"
            )
        # One model in memory: generation calls from the per-view threads take turns.
        self._lock = threading.Lock()

    @classmethod
    def from_pretrained(cls, cfg: PlannerConfig) -> QwenVLTransformersVLM:
        from transformers import (
            AutoImageProcessor,
            AutoTokenizer,
            Qwen2_5_VLForConditionalGeneration,
        )

        path = resolve_checkpoint(cfg.transformers_model, cfg.allow_download, "transformers_model")
        tokenizer = AutoTokenizer.from_pretrained(path)
        image_processor = AutoImageProcessor.from_pretrained(path)
        dtype = cfg.transformers_dtype if cfg.transformers_dtype != "auto" else "auto"
        model = Qwen2_5_VLForConditionalGeneration.from_pretrained(path, dtype=dtype)
        model = model.to(cfg.transformers_device).eval()
        return cls(cfg, model, tokenizer, image_processor, _chat_template(path, tokenizer))

    def describe(self) -> str:
        return f"model {self.cfg.transformers_model!r} on {self.cfg.transformers_device}"

    def complete(
        self,
        view: str,
        image: np.ndarray,
        instruction: str,
        scene_objects: Sequence[str] | None,
    ) -> Reply:
        import torch

        sent, system, user = self.prepare(image, instruction, scene_objects)
        messages = [
            {"role": "system", "content": [{"type": "text", "text": system}]},
            {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": user}]},
        ]
        text = self.tokenizer.apply_chat_template(
            messages, chat_template=self.chat_template, tokenize=False, add_generation_prompt=True
        )
        if text.count(IMAGE_PAD) != 1:
            raise InputError(
                f"chat template produced {text.count(IMAGE_PAD)} image slots; expected 1"
            )
        vision = self.image_processor(images=[Image.fromarray(sent)], return_tensors="pt")
        grid = vision["image_grid_thw"]
        merge = int(getattr(self.image_processor, "merge_size", 2))
        text = text.replace(IMAGE_PAD, IMAGE_PAD * (int(grid[0].prod()) // merge**2))
        enc = self.tokenizer([text], return_tensors="pt")
        device = self.model.device
        with self._lock, torch.inference_mode():
            try:
                out = self._generate(enc, vision, grid, device)
            except (RuntimeError, MemoryError) as e:  # out of memory, a device error: not an answer
                detail = safe(f"{type(e).__name__}: {e}", MAX_REASON_CHARS)
                raise BackendUnavailable(self.name, self.describe(), detail) from e
        reply = self.tokenizer.decode(out[0, enc["input_ids"].shape[1] :], skip_special_tokens=True)
        patch = int(getattr(self.image_processor, "patch_size", 14))
        seen_wh = (int(grid[0, 2]) * patch, int(grid[0, 1]) * patch)
        return Reply(reply, seen_wh)

    def _generate(self, enc: Any, vision: Any, grid: Any, device: Any) -> Any:
        return self.model.generate(
            input_ids=enc["input_ids"].to(device),
            attention_mask=enc["attention_mask"].to(device),
            pixel_values=vision["pixel_values"].to(device, self.model.dtype),
            image_grid_thw=grid.to(device),
            max_new_tokens=self.cfg.max_new_tokens,
            do_sample=self.cfg.temperature > 0,
            **({"temperature": self.cfg.temperature} if self.cfg.temperature > 0 else {}),
        )
