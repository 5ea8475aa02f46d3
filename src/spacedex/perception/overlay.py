"""Draw each view's answer onto its image, side by side, for demos and debugging."""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from spacedex.io import atomic_write_bytes
from spacedex.perception.answers import ViewAnswer
from spacedex.perception.imaging import check_rgb
from spacedex.perception.plan import Plan, TargetNotVisible

CHOSEN, OTHER, FAILED, BLOCKER = (40, 220, 80), (255, 200, 0), (230, 50, 50), (80, 160, 255)


def _label(a: ViewAnswer, chosen: bool) -> str:
    if a.status == "failed":
        return f"{a.view}: failed ({(a.reason or '')[:40]})"
    if a.status == "not_visible":
        return f"{a.view}: not visible"
    return f"{a.view}: c={a.confidence:.2f}" + ("  << chosen" if chosen else "")


def draw_overlay(
    images: Mapping[str, np.ndarray],
    result: Plan | TargetNotVisible,
    path: str | os.PathLike | None = None,
    views: Sequence[str] | None = None,
) -> np.ndarray:
    """One row of views: target box and confidence per view, the chosen view framed in green,
    blockers' boxes in blue. Returns the composite (H, sum W, 3) uint8; writes a PNG if ``path``."""
    views = list(views) if views is not None else [v for v in result.answers if v in images]
    chosen = result.view if isinstance(result, Plan) else None
    font = ImageFont.load_default()
    tiles = []
    for v in views:
        img = Image.fromarray(check_rgb(f"images[{v!r}]", images[v])).convert("RGB")
        draw = ImageDraw.Draw(img)
        w, h = img.size
        a = result.answers.get(v)
        line = max(1, round(min(w, h) / 160))
        if a is not None:
            for b in a.blockers:
                if b.box is not None:
                    draw.rectangle(b.box, outline=BLOCKER, width=line)
                    draw.text((b.box[0] + 2, b.box[1] + 2), b.name, fill=BLOCKER, font=font)
            colour = FAILED if a.status == "failed" else CHOSEN if v == chosen else OTHER
            if a.box is not None:
                draw.rectangle(a.box, outline=colour, width=2 * line)
            text = _label(a, v == chosen)
            tw = draw.textlength(text, font=font)
            draw.rectangle((0, 0, tw + 6, 14), fill=(0, 0, 0))
            draw.text((3, 2), text, fill=colour, font=font)
        if v == chosen:
            draw.rectangle((0, 0, w - 1, h - 1), outline=CHOSEN, width=3 * line)
        tiles.append(np.asarray(img))
    height = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in tiles]
    composite = np.concatenate(tiles, axis=1)
    if path is not None:
        buf = io.BytesIO()
        Image.fromarray(composite).save(buf, format="PNG")
        atomic_write_bytes(path, buf.getvalue())
    return composite
