"""Frozen-backbone features, computed once per dataset frame instead of every training step.

With ``policy.freeze_backbone`` the DINOv2-class backbone is a fixed function of the image, and
the policy has no image augmentation, so its patch tokens for a frame are the same at every
step. :func:`dataset_features` runs the backbone over each kept episode's training-view head
images and wrist images once; training then feeds the tokens
(``SequenceDataset.set_features``) and the policy skips the backbone
(``VisionEncoder.forward(head_tokens=..., wrist_tokens=...)``). At run time nothing changes: the
agent hands the policy images, and the same backbone encodes them.

Each episode's tokens are kept in ``DIR/backbone_features/`` under (episode, view, seed,
backbone digest), written atomically as they are made, so a killed run keeps what it encoded
and a rerun (or a second model with the same backbone) encodes only what is missing.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spacedex.errors import ConfigError, InputError
from spacedex.io import atomic_write_bytes

FEATURES_DIR = "backbone_features"
# Half precision halves the cache; the tokens are layer-normed, so its 3 significant digits
# lose nothing the controller can use (tests/policy/test_feature_cache.py bounds the change).
STORE_DTYPE = np.float16


def backbone_digest(vision: Any) -> str:
    """12 hex digits of the SHA-256 of the backbone's weights and input size: tokens of other
    weights (or another resize) are never reused."""
    h = hashlib.sha256(f"size={vision.cfg.image_size}".encode())
    for name, t in sorted(vision.backbone_state().items()):
        h.update(name.encode())
        h.update(t.detach().to(torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


def feature_nbytes(dataset: Any, cfg: Any) -> int:
    """Bytes the head and wrist tokens of every sample take in memory (``STORE_DTYPE``)."""
    return len(dataset) * 2 * cfg.n_patches * cfg.vision_width * np.dtype(STORE_DTYPE).itemsize


@torch.no_grad()
def encode_frames(
    vision: Any, head_rgb: np.ndarray, wrist_rgb: np.ndarray, batch_size: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """(T, P, W) head and wrist patch tokens of (T, H, W, 3) uint8 images, in ``STORE_DTYPE``."""
    heads, wrists = [], []
    for i in range(0, len(head_rgb), batch_size):
        h, w = vision.patch_tokens(
            torch.from_numpy(np.ascontiguousarray(head_rgb[i : i + batch_size])),
            torch.from_numpy(np.ascontiguousarray(wrist_rgb[i : i + batch_size])),
        )
        heads.append(h.float().numpy().astype(STORE_DTYPE))
        wrists.append(w.float().numpy().astype(STORE_DTYPE))
    return np.concatenate(heads), np.concatenate(wrists)


def dataset_features(
    dataset: Any, vision: Any, progress: bool = False, batch_size: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """(len(dataset), P, W) head and wrist tokens, row j sample j's frame (its training view),
    from the frozen backbone of ``vision`` (a ``VisionEncoder``)."""
    from tqdm import tqdm

    if not vision.cfg.freeze_backbone:
        raise ConfigError(
            "backbone features can be cached only for a frozen backbone "
            "(policy.freeze_backbone=true): a trained one changes them every step"
        )
    r = dataset.reader
    folder = Path(r.directory) / FEATURES_DIR
    folder.mkdir(exist_ok=True)
    tag = backbone_digest(vision)
    shape = (vision.cfg.n_patches, vision.cfg.vision_width)
    was_training = vision.training
    vision.eval()
    heads, wrists = [], []
    try:
        kept = range(len(dataset.episode_ids))
        for k in tqdm(kept, desc="backbone features", unit="ep", disable=not progress):
            e, v = int(dataset.episode_ids[k]), int(dataset.views[k])
            n = len(dataset.episode_rows(k))
            path = folder / f"{e}_{v}_{r.episodes[e]['seed']}_{tag}.npz"
            if path.is_file():
                with np.load(path, allow_pickle=False) as z:
                    head, wrist = z["head"], z["wrist"]
            else:
                images = dataset.episode_images(k)
                head, wrist = encode_frames(
                    vision, images["head_rgb"], images["wrist_rgb"], batch_size
                )
                buffer = io.BytesIO()
                np.savez(buffer, head=head, wrist=wrist)
                atomic_write_bytes(path, buffer.getvalue())  # a killed run leaves no half file
            if head.shape != (n, *shape) or wrist.shape != (n, *shape):
                raise InputError(
                    f"{path}: tokens of shapes {head.shape} / {wrist.shape}, expected "
                    f"{(n, *shape)}; delete it to encode again"
                )
            heads.append(head)
            wrists.append(wrist)
    finally:
        vision.train(was_training)
    return np.concatenate(heads), np.concatenate(wrists)
