"""The masks the agent's own segmenter and tracker give along each demonstration, so that a
controller trains on the masks it will be shown at run time (``TrainConfig.mask_inputs``).

For each kept episode of a :class:`~spacedex.data.sequence.SequenceDataset`, on its training
view: the learned segmenter's mask from the box around the stored first-frame mask (the box
the ``sim`` planner gives), then the learned tracker frame by frame, as the agent's
``MaskFeed`` does in a trial (an empty mask where the tracker says the object is lost).

Each episode's masks are kept bit-packed in ``DIR/perceived_masks/`` under (episode, view,
seed, model), written atomically as they are made, so a killed run keeps what it tracked and
a rerun tracks only what is missing.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from spacedex.errors import InputError
from spacedex.io import atomic_write_bytes
from spacedex.perception.config import MaskConfig
from spacedex.perception.masks import mask_box

MASKS_DIR = "perceived_masks"


def _model_tag(cfg: MaskConfig) -> str:
    """A short digest of the learned weights, so masks of other weights are never reused."""
    from spacedex.perception.learned import weights_identity

    return weights_identity(cfg.learned_model)["sha256"][:10]


def track_episode(
    images: np.ndarray, first_mask: np.ndarray, segmenter: Any, tracker: Any
) -> np.ndarray:
    """(T, H, W) uint8 masks of one episode's frames ``images`` (T, H, W, 3): segmented from the
    box around ``first_mask`` on frame 0, tracked from frame 1 on. An episode whose box
    segments nothing gets the stored first mask on frame 0 and is tracked from it."""
    box = mask_box(first_mask)
    if box is None:
        raise InputError("the episode's first-frame mask is empty: no box to segment from")
    first = np.asarray(segmenter.segment(images[0], box), bool)
    if not first.any():
        first = np.asarray(first_mask, bool)
    out = np.zeros(images.shape[:3], np.uint8)
    out[0] = first
    tracker.start(images[0], first)
    for t in range(1, len(images)):
        out[t] = np.asarray(tracker.track(images[t]), bool)
    return out


def perceived_masks(
    dataset: Any, progress: bool = False, cfg: MaskConfig | None = None
) -> np.ndarray:
    """(len(dataset), H, W) uint8: sample j's frame's mask on its training view as the learned
    segmenter and tracker give it (row order of ``dataset``'s samples)."""
    from tqdm import tqdm

    from spacedex.perception.segmentation import make_segmenter
    from spacedex.perception.tracking import make_tracker

    cfg = cfg or MaskConfig(segmenter="learned", tracker="learned")
    if (cfg.segmenter, cfg.tracker) != ("learned", "learned"):
        raise InputError(f"perceived masks need the learned segmenter and tracker, got {cfg.segmenter!r}/{cfg.tracker!r}")  # fmt: skip
    r = dataset.reader
    folder = Path(r.directory) / MASKS_DIR
    folder.mkdir(exist_ok=True)
    tag = _model_tag(cfg)
    segmenter, tracker = make_segmenter(cfg), make_tracker(cfg)
    size = r.image_size
    parts = []
    kept = range(len(dataset.episode_ids))
    for k in tqdm(kept, desc="perceived masks", unit="ep", disable=not progress):
        e, v = int(dataset.episode_ids[k]), int(dataset.views[k])
        rows = dataset.episode_rows(k)
        path = folder / f"{e}_{v}_{r.episodes[e]['seed']}_{tag}.npy"
        if path.is_file():
            packed = np.load(path, allow_pickle=False)
            masks = np.unpackbits(packed, axis=-1, count=size).astype(np.uint8)
        else:
            span = slice(rows.start, rows.stop)
            images = r.read("head_rgb", (span, v), e)
            masks = track_episode(
                images, r.read("head_mask", (rows.start, v), e), segmenter, tracker
            )
            buffer = io.BytesIO()
            np.save(buffer, np.packbits(masks.astype(bool), axis=-1), allow_pickle=False)
            atomic_write_bytes(path, buffer.getvalue())  # a killed run leaves no half file
        if masks.shape != (len(rows), size, size):
            raise InputError(f"{path}: masks of shape {masks.shape}, expected {(len(rows), size, size)}; delete it to track again")  # fmt: skip
        parts.append(masks)
    return np.concatenate(parts)
