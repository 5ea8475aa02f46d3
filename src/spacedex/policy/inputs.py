"""Checks a deployment observation dict and turns it into the policy's batch tensors.

Deployment observation (contract with the env and the agent), one frame::

    head_rgb  (3, H, W, 3) uint8   left, front, right
    head_mask (3, H, W)    uint8   target mask per view (0/1; any non-zero counts as 1)
    wrist_rgb (h, w, 3)    uint8
    tactile   (5,)         float   (ignored, and optional, when the policy has use_tactile=False)
    proprio   (22,)        float
    view      int                  selected head view (ignored by head_view="front" policies)
    goal      (cfg.goal_dim,) float the goal vector of spacedex.perception.goal (goal_vector
                                   policies only), measured at the sub-task's start

With n_obs_steps = T > 1 every array gains a leading T axis (oldest first); a batch adds a
leading B axis before that, and ``view`` becomes (B,). Keys the policy does not use are ignored.
Head and wrist images may have any size; the policy resizes them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from spacedex.errors import InputError
from spacedex.policy.config import FRONT_VIEW, PolicyConfig


def _spec(cfg: PolicyConfig) -> dict[str, tuple[int, ...]]:
    """Per-frame trailing shapes; -1 is a free image size."""
    v = cfg.n_head_views
    spec = {
        "head_rgb": (v, -1, -1, 3),
        "head_mask": (v, -1, -1),
        "wrist_rgb": (-1, -1, 3),
        "proprio": (cfg.proprio_dim,),
    }
    if cfg.use_tactile:
        spec["tactile"] = (cfg.tactile_dim,)
    if cfg.goal_vector:
        spec["goal"] = (cfg.goal_dim,)
    return spec


def _as_array(name: str, value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value)
    except Exception as e:  # pragma: no cover - exotic objects
        raise InputError(f"observation[{name!r}] is not array-like: {e}") from e


def prepare_observation(
    obs: dict[str, Any], cfg: PolicyConfig
) -> tuple[dict[str, torch.Tensor], bool]:
    """Validate ``obs`` and return (batch tensors with B and T axes, whether it was batched).

    The returned head images are already the view the policy looks at: (B, T, H, W, 3).
    """
    if not isinstance(obs, dict):
        raise InputError(f"observation must be a dict, got {type(obs).__name__}")
    spec = _spec(cfg)
    missing = sorted(set(spec) - set(obs)) + ([] if "view" in obs else ["view"])
    if missing:
        raise InputError(
            f"observation is missing {missing}; expected keys {sorted([*spec, 'view'])}"
        )
    t_axes = 1 if cfg.n_obs_steps > 1 else 0
    arrays = {k: _as_array(k, obs[k]) for k in spec}
    extra = arrays["proprio"].ndim - 1 - t_axes
    if extra not in (0, 1):
        raise InputError(
            f"observation['proprio'] has shape {arrays['proprio'].shape}; expected "
            f"{'(T, ' if t_axes else '('}{cfg.proprio_dim}) or with a leading batch axis "
            f"(n_obs_steps={cfg.n_obs_steps})"
        )
    batched = extra == 1
    lead = (1 if batched else 0) + t_axes
    out: dict[str, torch.Tensor] = {}
    lead_shape: tuple[int, ...] | None = None
    for k, trailing in spec.items():
        a = arrays[k]
        ok = a.ndim == lead + len(trailing) and all(
            w in (-1, s) for w, s in zip(trailing, a.shape[lead:], strict=True)
        )
        if not ok:
            want = ("B, " if batched else "") + ("T, " if t_axes else "")
            dims = ", ".join("H" if w == -1 else str(w) for w in trailing)
            raise InputError(f"observation[{k!r}] has shape {a.shape}; expected ({want}{dims})")
        if lead_shape is None:
            lead_shape = a.shape[:lead]
        elif a.shape[:lead] != lead_shape:
            raise InputError(
                f"observation[{k!r}] leading shape {a.shape[:lead]} differs from {lead_shape}"
            )
        if t_axes and a.shape[lead - 1] != cfg.n_obs_steps:
            raise InputError(
                f"observation[{k!r}] has {a.shape[lead - 1]} steps; policy needs "
                f"n_obs_steps={cfg.n_obs_steps}"
            )
        if k.endswith("rgb"):
            if a.dtype != np.uint8:
                raise InputError(f"observation[{k!r}] must be uint8 RGB, got dtype {a.dtype}")
        elif k == "head_mask":
            if a.dtype not in (np.uint8, np.bool_):
                raise InputError(f"observation['head_mask'] must be uint8 0/1, got {a.dtype}")
            a = (a > 0).astype(np.uint8)
        else:
            if not np.issubdtype(a.dtype, np.number):
                raise InputError(f"observation[{k!r}] must be numeric, got dtype {a.dtype}")
            a = a.astype(np.float32)
            if not np.isfinite(a).all():
                raise InputError(f"observation[{k!r}] contains NaN or inf: {a}")
        x = torch.from_numpy(np.ascontiguousarray(a))
        if not batched:
            x = x.unsqueeze(0)
        if not t_axes:
            x = x.unsqueeze(1)
        out[k] = x
    if out["head_mask"].shape[-2:] != out["head_rgb"].shape[-3:-1]:
        raise InputError(
            f"observation['head_mask'] is {tuple(out['head_mask'].shape[-2:])} pixels but "
            f"head_rgb is {tuple(out['head_rgb'].shape[-3:-1])}"
        )
    b = out["proprio"].shape[0]
    view = np.asarray(obs["view"])
    if view.shape not in ((), (b,)) or not np.issubdtype(view.dtype, np.integer):
        raise InputError(f"observation['view'] must be an int (or (B,) ints), got {obs['view']!r}")
    view_t = torch.as_tensor(view, dtype=torch.long).reshape(-1).expand(b).clone()
    if ((view_t < 0) | (view_t >= cfg.n_head_views)).any():
        raise InputError(f"observation['view']={obs['view']!r} must be in [0, {cfg.n_head_views})")
    if cfg.head_view == "front":
        view_t.fill_(FRONT_VIEW)
    idx = torch.arange(b)
    out["head_rgb"] = out["head_rgb"][idx, :, view_t]  # (B, T, H, W, 3)
    out["head_mask"] = out["head_mask"][idx, :, view_t]
    out["view"] = view_t
    if not cfg.use_tactile:
        out["tactile"] = torch.zeros(*out["proprio"].shape[:2], cfg.tactile_dim)
    return out, batched
