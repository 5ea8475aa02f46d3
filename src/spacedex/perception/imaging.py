"""Image plumbing shared by the VLM back-ends: checks, the size sent to the model, PNG data URLs."""

from __future__ import annotations

import base64
import io

import numpy as np
from PIL import Image

from spacedex.errors import InputError


def check_rgb(name: str, image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(
            f"{name} has shape {image.shape} dtype {image.dtype}; expected (H, W, 3) uint8"
        )
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise InputError(f"{name} has shape {image.shape}; expected at least 2 x 2 pixels")
    return image


def send_size(
    height: int, width: int, long_side: int, factor: int, min_side: int
) -> tuple[int, int]:
    """(h, w) to send: aspect kept, long side ~ ``long_side``, both multiples of ``factor``.

    Sending exactly a size Qwen2.5-VL's processor would not resize again keeps its absolute-pixel
    boxes in the frame of the image we sent, so scaling back is a plain ratio.
    """
    scale = long_side / max(height, width)

    def snap(v: float) -> int:
        return max(min_side, int(round(v * scale / factor)) * factor, factor)

    return snap(height), snap(width)


def resize_rgb(image: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    if image.shape[:2] == tuple(size_hw):
        return image
    pil = Image.fromarray(image).resize((size_hw[1], size_hw[0]), Image.Resampling.BICUBIC)
    return np.asarray(pil)


def png_data_url(image: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
