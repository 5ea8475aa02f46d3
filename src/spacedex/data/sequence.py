"""SequenceDataset: training windows of n_obs_steps observations + H_a future actions.

Sample t of an episode [s, e) uses observation frames t-n_obs_steps+1 .. t and actions
t .. t+H_a-1. Indices outside the episode are clamped to its first / last frame (the last
action is repeated: "hold the final target"); :func:`window_indices` is the one place that does
it. Episodes are chosen by the policy config's data fields (recovery / failure filter), and each
episode trains on one head view, picked once per episode the way the planner picks one view at
the start of a trial (``train_view_rule``):

- "largest_mask": the view where the target's mask covers most pixels at the episode's first
  frame (the least occluded view; stands in for the VLM's highest-confidence view), or the
  episode's own ``view`` where its record has one (a takeover episode of
  ``spacedex.expert.dagger`` keeps the view its policy ran on),
- "front": always the front camera (also forced by policies with head_view="front").
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import Dataset

from spacedex.data.reader import DatasetReader
from spacedex.data.schema import FRONT_VIEW, IMAGE_KEYS, is_recovery, largest_mask_view
from spacedex.errors import InputError

if TYPE_CHECKING:  # the data stage does not import the policy at run time
    from spacedex.policy.config import PolicyConfig


def window_indices(
    t: int, start: int, end: int, n_obs: int, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(observation rows, action rows, action padding mask) of the window at absolute row t."""
    obs = np.clip(np.arange(t - n_obs + 1, t + 1), start, end - 1)
    raw = np.arange(t, t + horizon)
    return obs, np.minimum(raw, end - 1), raw >= end


def resize_rgb_uint8(rgb: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, size, size, 3) uint8 by the resize the policy applies to its
    inputs (``policy.vision.resize_uint8`` on the channels-last view): the same values."""
    from spacedex.policy.vision import resize_uint8  # only when caching for a policy's size

    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2)
    return resize_uint8(x, size).permute(0, 2, 3, 1).contiguous().numpy()


class SequenceDataset(Dataset):
    def __init__(
        self,
        reader: DatasetReader | str | os.PathLike,
        horizon: int = 32,
        n_obs_steps: int = 1,
        include_recovery: bool = True,
        include_failures: bool = False,
        view_rule: str = "largest_mask",
        image_size: int | None = None,
    ) -> None:
        self.reader = reader if isinstance(reader, DatasetReader) else DatasetReader(reader)
        # Refuse data at another resolution (when asked) or for another robot layout up front,
        # rather than failing or silently mis-training inside the first batch.
        self.reader.require(image_size=image_size)
        if view_rule not in ("largest_mask", "front"):
            raise InputError(f"view_rule={view_rule!r}; expected 'largest_mask' or 'front'")
        self.horizon, self.n_obs_steps = int(horizon), int(n_obs_steps)
        r = self.reader
        keep = [
            i
            for i, meta in enumerate(r.episodes)
            if (include_recovery or not is_recovery(meta))
            and (include_failures or meta.get("success", True))
        ]
        if not keep:
            raise InputError(
                f"no episode of {r.directory} passes the filter (include_recovery={include_recovery}, "
                f"include_failures={include_failures}); it has {r.n_episodes} episodes"
            )
        self.episode_ids = np.asarray(keep, dtype=np.int64)
        starts, ends = r.episode_starts[keep], r.episode_ends[keep]
        self.views = np.asarray(
            [self._view(s, view_rule, r.episodes[i]) for i, s in zip(keep, starts, strict=True)],
            dtype=np.int64,
        )
        lengths = ends - starts
        # Row t of sample i and the episode it belongs to (position in the kept list).
        self._ep_of_sample = np.repeat(np.arange(len(keep)), lengths)
        self._rows = np.concatenate([np.arange(s, e) for s, e in zip(starts, ends, strict=True)])
        self._starts, self._ends = starts, ends
        self._low = r.low_dim  # actions / proprio / tactile in memory
        self._images: dict[str, np.ndarray] | None = None
        self._goals: np.ndarray | None = None
        self._masks: np.ndarray | None = None
        self._features: dict[str, np.ndarray] | None = None

    def set_goals(self, goals: np.ndarray) -> None:
        """Give every sample its episode's goal vector: (len(episode_ids), GOAL_DIM), row k for
        kept episode k (``spacedex.data.goals.episode_goals``)."""
        goals = np.asarray(goals, np.float32)
        if goals.ndim != 2 or len(goals) != len(self.episode_ids):
            raise InputError(
                f"goals has shape {goals.shape}; expected ({len(self.episode_ids)}, GOAL_DIM), "
                "one row per kept episode"
            )
        self._goals = goals

    def set_masks(self, masks: np.ndarray) -> None:
        """Show every sample other head masks of its training view than the stored ones:
        (len(self), H, W) uint8, row j sample j's frame (the agent's own segmenter and
        tracker along the demo: ``spacedex.perception.dataset_masks``)."""
        masks = np.asarray(masks)
        size = self.reader.image_size
        if masks.shape != (len(self), size, size) or masks.dtype != np.uint8:
            raise InputError(
                f"masks are {masks.dtype} {masks.shape}; expected uint8 ({len(self)}, {size}, "
                f"{size}), one per sample"
            )
        if self._images is not None:  # the cache holds sample j's frame in row j too
            self._images["head_mask"] = masks
        self._masks = masks

    def set_features(self, head_tokens: np.ndarray, wrist_tokens: np.ndarray) -> None:
        """Give every sample its frame's head and wrist tokens from a frozen backbone in place
        of the two RGB images: (len(self), P, W) each, row j sample j's frame
        (``spacedex.policy.feature_cache.dataset_features``). Samples then carry
        ``head_tokens``/``wrist_tokens`` and no ``head_rgb``/``wrist_rgb``."""
        for name, a in (("head_tokens", head_tokens), ("wrist_tokens", wrist_tokens)):
            if a.ndim != 3 or len(a) != len(self):
                raise InputError(
                    f"{name} has shape {a.shape}; expected ({len(self)}, n_patches, width), "
                    "one row per sample"
                )
        self._features = {"head_tokens": head_tokens, "wrist_tokens": wrist_tokens}
        if self._images is not None:  # the images the tokens replace are not read again
            for key in ("head_rgb", "wrist_rgb"):
                self._images.pop(key, None)

    def episode_images(self, k: int) -> dict[str, np.ndarray]:
        """Kept episode ``k``'s head images of its training view, their masks and its wrist
        images, one row per frame (from the in-memory cache when there is one)."""
        if self._images is not None and "head_rgb" in self._images:
            rows = self.episode_samples(k)
            return {key: a[rows.start : rows.stop] for key, a in self._images.items()}
        e = self.episode_rows(k)
        return self._read_images(int(self.episode_ids[k]), int(self.views[k]), slice(e.start, e.stop))  # fmt: skip

    def image_nbytes(self, rgb_size: int | None = None) -> int:
        """Bytes the images this dataset reads take decoded: one head view, its mask, the wrist
        (RGB at ``rgb_size`` when given, as :meth:`cache_images` keeps them)."""
        s = self.reader.image_size
        r = s if rgb_size is None else min(int(rgb_size), s)
        return len(self._rows) * (s * s + 2 * 3 * r * r)

    def cache_images(self, rgb_size: int | None = None) -> None:
        """Decode every kept episode's images of its training view into memory, once.

        Decoding zarr chunks costs about as much as a small model's training step on CPU; with
        the images in RAM (``image_nbytes``) the loader stops being the bottleneck.
        ``rgb_size`` (the policy's ``image_size``) keeps the RGB images resized to it, by the
        policy's own uint8 antialiased resize, so a sample reaches the encoder unchanged while
        taking a fraction of the memory (masks stay full size: the policy resizes them as 0/1).
        Cache row j holds dataset row ``self._rows[j]`` (sample j's frame).
        """
        size = None if rgb_size is None or rgb_size >= self.reader.image_size else int(rgb_size)
        parts = []
        for k, (s, e) in enumerate(zip(self._starts, self._ends, strict=True)):
            part = self._read_images(int(self.episode_ids[k]), int(self.views[k]), slice(s, e))
            if size is not None:
                for key in ("head_rgb", "wrist_rgb"):
                    part[key] = resize_rgb_uint8(part[key], size)
            parts.append(part)
        self._images = {key: np.concatenate([p[key] for p in parts]) for key in IMAGE_KEYS}
        if self._masks is not None:
            self._images["head_mask"] = self._masks

    def _read_images(
        self, episode: int, view: int, rows: slice, rgb: bool = True
    ) -> dict[str, np.ndarray]:
        """``rows`` of the head view ``view``, its mask and the wrist image (only the mask
        without ``rgb``), from zarr."""
        read = self.reader.read
        out = {"head_mask": read("head_mask", (rows, view), episode)}
        if rgb:
            out["head_rgb"] = read("head_rgb", (rows, view), episode)
            out["wrist_rgb"] = read("wrist_rgb", rows, episode)
        return out

    @classmethod
    def from_config(
        cls, reader: DatasetReader | str | os.PathLike, cfg: PolicyConfig
    ) -> SequenceDataset:
        r = reader if isinstance(reader, DatasetReader) else DatasetReader(reader)
        n_joints = (r.robot or {}).get("n_joints", cfg.action_dim)
        if n_joints != cfg.action_dim or n_joints != cfg.proprio_dim:
            raise InputError(
                f"{r.path} stores {n_joints}-D proprio/actions; the policy expects "
                f"proprio_dim={cfg.proprio_dim}, action_dim={cfg.action_dim}"
            )
        return cls(
            r,
            horizon=cfg.horizon,
            n_obs_steps=cfg.n_obs_steps,
            include_recovery=cfg.include_recovery,
            include_failures=cfg.include_failures,
            view_rule="front" if cfg.head_view == "front" else cfg.train_view_rule,
        )

    def _view(self, first_row: int, rule: str, meta: dict[str, Any]) -> int:
        if rule == "front":
            return FRONT_VIEW
        if meta.get("view") is not None:
            return int(meta["view"])
        return largest_mask_view(self.reader.read("head_mask", first_row))

    def __len__(self) -> int:
        return len(self._rows)

    def episode_samples(self, k: int) -> range:
        """Sample indices of kept episode ``k`` (position in ``episode_ids``), one per frame."""
        first = int(np.searchsorted(self._ep_of_sample, k, side="left"))
        return range(first, first + int(self._ends[k] - self._starts[k]))

    def episode_rows(self, k: int) -> range:
        """Dataset rows of kept episode ``k``: row ``episode_rows(k)[f]`` is sample
        ``episode_samples(k)[f]``'s frame."""
        return range(int(self._starts[k]), int(self._ends[k]))

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = int(self._ep_of_sample[i])
        t, s, e, view = (
            int(self._rows[i]),
            int(self._starts[k]),
            int(self._ends[k]),
            int(self.views[k]),
        )
        obs_rows, act_rows, pad = window_indices(t, s, e, self.n_obs_steps, self.horizon)
        lo, hi = int(obs_rows[0]), int(obs_rows[-1]) + 1
        sel = obs_rows - lo  # contiguous read, then repeat clamped rows
        ep = int(self.episode_ids[k])
        base = i - (t - s)  # cache row (and mask row) of the episode's first frame
        if self._images is not None:
            images = {key: a[base + lo - s : base + hi - s] for key, a in self._images.items()}
        else:
            images = self._read_images(ep, view, slice(lo, hi), rgb=self._features is None)
            if self._masks is not None:
                images["head_mask"] = self._masks[base + lo - s : base + hi - s]
        if self._features is not None:
            images.update({k: a[base + lo - s : base + hi - s] for k, a in self._features.items()})
        sample = {
            **{key: torch.from_numpy(a[sel]) for key, a in images.items()},
            "proprio": torch.from_numpy(self._low["proprio"][obs_rows]),
            "tactile": torch.from_numpy(self._low["tactile"][obs_rows]),
            "view": torch.tensor(view, dtype=torch.long),
            "action": torch.from_numpy(self._low["action"][act_rows]),
            "action_is_pad": torch.from_numpy(pad),
            "episode": torch.tensor(ep),
            "frame": torch.tensor(t - s),
        }
        if self._goals is not None:  # measured at the episode's start, the same every step
            sample["goal"] = torch.from_numpy(np.tile(self._goals[k], (self.n_obs_steps, 1)))
        return sample
