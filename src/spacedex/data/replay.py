"""``spacedex replay DIR --episode I --out FILE.mp4``: watch one stored episode.

Each video frame shows the three head views (target mask tinted red) and the wrist view side by
side, above a strip with the five fingertips' reduced tactile forces over the whole episode and
a cursor at the current frame. The strip is drawn once with matplotlib; per frame only the
cursor is painted, so replay costs about as much as encoding. Frames are streamed to the
encoder in blocks (a 518 px episode does not fit in memory at once) and the file is written
under a temporary name, renamed when complete.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.data.reader import DatasetReader
from spacedex.data.schema import HEAD_VIEWS
from spacedex.errors import InputError, SpaceDexError, describe_os_error
from spacedex.outputs import check_output_file

FINGER_NAMES = ("thumb", "index", "middle", "ring", "little")
MASK_RGB = np.array([255, 40, 40], np.float32)
MASK_ALPHA = 0.45
BLOCK = 32  # frames read and encoded at a time


def _tile_scale(image_size: int, min_tile: int) -> int:
    return max(1, -(-min_tile // image_size))


def _upscale(img: np.ndarray, k: int) -> np.ndarray:
    return img if k == 1 else img.repeat(k, axis=-3).repeat(k, axis=-2)


def compose_views(head_rgb: np.ndarray, head_mask: np.ndarray, wrist_rgb: np.ndarray, k: int):
    """(T, 3, S, S, 3) + (T, 3, S, S) + (T, S, S, 3) -> (T, kS, 4kS, 3) uint8."""
    m = head_mask[..., None].astype(np.float32) * MASK_ALPHA
    tinted = (head_rgb.astype(np.float32) * (1 - m) + MASK_RGB * m).astype(np.uint8)
    views = [tinted[:, v] for v in range(tinted.shape[1])] + [wrist_rgb]
    return _upscale(np.concatenate(views, axis=2), k)


def tactile_strip(
    tactile: np.ndarray, t: np.ndarray, width: int, height: int, title: str
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The force plot as (height, width, 3) uint8, the pixel column of every frame, and the
    (top, bottom) pixel rows of the plot area."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    ax = fig.add_axes((0.07, 0.22, 0.8, 0.5))
    for i, name in enumerate(FINGER_NAMES):
        ax.plot(t, tactile[:, i], lw=1.2, label=name)
    ax.set_xlim(float(t[0]), float(t[-1]) if len(t) > 1 else float(t[0]) + 1.0)
    top = float(np.max(tactile)) if tactile.size else 0.0
    ax.set_ylim(0.0, max(top * 1.1, 0.1))
    ax.set_xlabel("time (s)", fontsize=7, labelpad=0)
    ax.tick_params(labelsize=6, pad=1)
    ax.legend(fontsize=6, title="force (N)", title_fontsize=6, loc="upper left",
              bbox_to_anchor=(1.01, 1.15), frameon=False)  # fmt: skip
    fig.suptitle(title, fontsize=7, y=0.98)
    canvas = FigureCanvasAgg(fig)  # no pyplot: no global state, no display needed
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    h = img.shape[0]
    cols = ax.transData.transform(np.column_stack([t, np.zeros_like(t)]))[:, 0]
    x0, y0, x1, y1 = ax.bbox.extents  # display coordinates, origin at the bottom left
    cols = np.clip(np.round(cols).astype(int), int(x0), int(x1) - 1)
    return img, cols, (int(h - y1), int(h - y0))


def _pad_to(frames: np.ndarray, multiple: int = 16) -> np.ndarray:
    h, w = frames.shape[1:3]
    ph, pw = -h % multiple, -w % multiple
    if ph or pw:
        frames = np.pad(frames, ((0, 0), (0, ph), (0, pw), (0, 0)))
    return frames


def replay(
    directory: str | os.PathLike,
    episode: int,
    out: str | os.PathLike,
    fps: float | None = None,
    min_tile: int = 128,
) -> dict[str, Any]:
    import imageio.v2 as imageio

    reader = DatasetReader(directory)
    start, end = reader.episode_range(episode)
    meta = reader.episodes[episode]
    n = end - start
    k = _tile_scale(reader.image_size, min_tile)
    tile = reader.image_size * k
    width = tile * (len(HEAD_VIEWS) + 1)
    strip_h = max(144, tile // 2)
    low = reader.episode(episode, keys=("tactile", "timestamp"))
    outcome = "success" if meta.get("success") else f"failure ({meta.get('failure') or '?'})"
    pert = meta.get("perturbation")
    title = (
        f"episode {episode}, seed {meta.get('seed')}: layer {meta.get('layer')} "
        f"{meta.get('category')}, {outcome}"
        + (f", {pert} at step {meta.get('perturbation_step')}" if pert else "")
        + f"\n{meta.get('instruction')}   (left, front, right: mask red; wrist)"
    )
    strip, cols, (row0, row1) = tactile_strip(
        low["tactile"], low["timestamp"], width, strip_h, title
    )
    out = Path(out)
    if out.suffix.lower() != ".mp4":
        raise InputError(f"--out {str(out)!r}: expected a file name ending in .mp4")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    fps = float(fps or reader.control_hz)
    writer = imageio.get_writer(tmp, fps=fps, macro_block_size=1, codec="libx264", quality=7)
    size = None
    try:
        for b in range(start, end, BLOCK):
            e = min(b + BLOCK, end)
            rows = slice(b, e)
            top = compose_views(
                reader.read("head_rgb", rows, episode),
                reader.read("head_mask", rows, episode),
                reader.read("wrist_rgb", rows, episode),
                k,
            )
            bottom = np.repeat(strip[None], e - b, axis=0)
            for j in range(e - b):
                c = cols[b - start + j]
                bottom[j, row0:row1, max(c - 1, 0) : c + 1] = 0  # the cursor
            frames = _pad_to(np.concatenate([top, bottom], axis=1))
            size = frames.shape[1:3]
            for f in frames:
                writer.append_data(f)
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise
    writer.close()
    os.replace(tmp, out)
    return {"out": str(out), "episode": episode, "frames": n, "fps": fps, "size_hw": list(size)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spacedex replay", description=__doc__.splitlines()[0])
    p.add_argument("dir", help="dataset directory (holds dataset.zarr)")
    p.add_argument("--episode", type=int, default=0, help="episode index (0-based)")
    p.add_argument("--out", default=None, help="mp4 file (default DIR/replay_episodeI.mp4)")
    p.add_argument("--fps", type=float, default=None, help="default: the dataset's control rate")
    p.add_argument("--min-tile", type=int, default=128, help="views are upscaled to at least this")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = build_parser().parse_args(argv)
    try:
        out = a.out or Path(a.dir) / f"replay_episode{a.episode}.mp4"
        if a.min_tile < 16:
            raise InputError(f"--min-tile {a.min_tile}: expected at least 16 pixels")
        if Path(out).suffix.lower() != ".mp4":
            raise InputError(f"--out {out}: expected a path ending in .mp4")
        # An existing mp4 is a replay the user asks to redo; any other file is refused.
        check_output_file(out, "--out", lambda p: p.suffix.lower() == ".mp4")
        summary = replay(a.dir, a.episode, out, fps=a.fps, min_tile=a.min_tile)
    except (SpaceDexError, OSError) as e:
        msg = describe_os_error(e) if isinstance(e, OSError) else e
        print(f"spacedex replay: error: {msg}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0
