"""mp4 videos of trials (the env's 2x2 tile of left, front, right and wrist views)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from spacedex.errors import InputError


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 20) -> Path:
    """Encode H.264 with imageio-ffmpeg, written to a temporary name and renamed when complete."""
    import imageio.v2 as imageio

    if len(frames) == 0:
        raise InputError(f"no frames to write to {path}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    # macro_block_size=8 keeps small tiles (e.g. 2 x 48 px) without ffmpeg rescaling warnings.
    imageio.mimwrite(tmp, [np.asarray(f, np.uint8) for f in frames], fps=fps, macro_block_size=8)
    os.replace(tmp, path)
    return path
