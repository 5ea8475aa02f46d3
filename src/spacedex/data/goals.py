"""Each episode's goal vector (``spacedex.perception.goal``), for policies that are told it.

A dataset stores images, masks and joints, not depth. A scene is a pure function of its seed
and split (docs/world.md), so the goal vector of an episode's first frame is measured on the
rebuilt scene: the depth image of the episode's training view, the mask stored in the dataset
for that view (what the policy sees), and the goal's name. The vectors are kept in
``DIR/goal_vectors.json`` by (episode, view, seed) and only missing ones are measured; a key
ending in ``/shelf`` holds a vector with the ``SHELF_FIELDS`` appended to the ``goal_fields``.
A demo that starts after a real removal (``removed``) cannot be rebuilt from its seed: its
vectors were measured while it was collected and are stored with the episode.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from spacedex.data.first_frame import start_first_subtask
from spacedex.data.reader import DatasetReader
from spacedex.errors import InputError
from spacedex.io import atomic_write_json

GOALS_NAME = "goal_vectors.json"
SAVE_EVERY = 50  # episodes measured between writes of the cache


def _load(path: Path) -> dict[str, list[float]]:
    try:
        return dict(json.loads(path.read_text())["goals"])
    except (OSError, ValueError, KeyError, TypeError):
        return {}  # absent or unreadable: measure again


def episode_goals(
    reader: DatasetReader | str | os.PathLike,
    episodes: np.ndarray,
    views: np.ndarray,
    progress: bool = False,
    shelf: bool = False,
) -> np.ndarray:
    """(len(episodes), goal_dim(shelf)) float32: the goal vector of each episode's first frame
    in its view ``views[k]`` (an index of HEAD_CAMERAS), with the shelf fields if ``shelf``."""
    from tqdm import tqdm

    from spacedex.perception.goal import GOAL_DIM

    r = reader if isinstance(reader, DatasetReader) else DatasetReader(reader)
    path = r.directory / GOALS_NAME
    known = _load(path)

    def key(e: int, v: int) -> str:  # the seed too: a recollected dataset misses the cache
        return f"{int(e)}/{int(v)}/{r.episodes[int(e)]['seed']}" + ("/shelf" if shelf else "")

    for e, v in zip(episodes, views, strict=True):
        stored = r.episodes[int(e)].get("goal_vectors")
        if stored is None:
            continue
        name = f"{int(v)}/shelf" if shelf else f"{int(v)}"
        if name not in stored:
            raise InputError(f"{r.directory}: episode {int(e)}'s first frame shows no goal in head view {int(v)}: no goal vector")  # fmt: skip
        known[key(e, v)] = stored[name]
    todo = [(e, v) for e, v in zip(episodes, views, strict=True) if key(e, v) not in known]
    if todo:
        env = _rebuild_env()
        try:
            for i, (e, v) in enumerate(
                tqdm(todo, desc="goal vectors", unit="ep", disable=not progress), 1
            ):
                rebuild_first_frame(env, r, int(e))
                mask = r.read("head_mask", (r.episode_range(int(e))[0], int(v)), int(e))
                goal = measure_goal(env, int(v), r.image_size, mask, shelf=shelf)
                known[key(e, v)] = goal.tolist()
                if i % SAVE_EVERY == 0 or i == len(todo):  # a killed run keeps what it measured
                    atomic_write_json(path, {"goal_fields": GOAL_DIM, "goals": known})
        finally:
            env.close()
    return np.asarray([known[key(e, v)] for e, v in zip(episodes, views, strict=True)], np.float32)


def measure_goal(
    env, view: int | None, size: int, mask: np.ndarray | None = None, shelf: bool = False
) -> np.ndarray:
    """(goal_dim(shelf),) the goal vector of ``env``'s current goal in head view ``view`` (an
    index of HEAD_CAMERAS; None: the view where the goal's mask is largest) on a ``size``-pixel
    depth image, with ``mask`` (default: the goal's segmentation at that size), and with the
    shelf fields of the scene's shelf if ``shelf``."""
    from spacedex.perception.goal import goal_vector
    from spacedex.sim.cameras import CameraRig
    from spacedex.sim.config import HEAD_CAMERAS

    u = getattr(env, "unwrapped", env)
    rig = CameraRig(u.model, size, u.world.seg_lookup)
    try:
        if view is None:
            masks = [rig.segmentation(u.data, c) == u.goal_index for c in HEAD_CAMERAS]
            view = int(np.argmax([m.sum() for m in masks]))
            if not masks[view].any():
                raise InputError(f"goal {u.goal!r} is hidden in every head view: no depth point")
            mask = masks[view] if mask is None else mask
        cam = HEAD_CAMERAS[view]
        depth = rig.depth(u.data, cam)
        if mask is None:
            mask = rig.segmentation(u.data, cam) == u.goal_index
    finally:
        rig.close()
    bay = (u.world.scene.shelf_variant, float(u.cfg.shelf_front_x)) if shelf else None
    return goal_vector(depth, mask, u.head_camera(cam), u.goal, shelf=bay)


def first_frame_goals(env, masks: np.ndarray) -> dict[str, list[float]]:
    """The goal vector of ``env``'s goal now in each head view where its mask shows it, with
    (key ``"v/shelf"``) and without (``"v"``) the shelf fields, on depth at the masks' size;
    ``masks`` (views, H, W) as observed. For an episode's meta where its first frame cannot be
    rebuilt."""
    from spacedex.perception.goal import goal_vector
    from spacedex.sim.cameras import CameraRig
    from spacedex.sim.config import HEAD_CAMERAS

    u = getattr(env, "unwrapped", env)
    masks = np.asarray(masks)
    bay = (u.world.scene.shelf_variant, float(u.cfg.shelf_front_x))
    rig = CameraRig(u.model, masks.shape[-1], u.world.seg_lookup)
    out: dict[str, list[float]] = {}
    try:
        for v, cam in enumerate(HEAD_CAMERAS):
            if not masks[v].any():
                continue
            depth, camera = rig.depth(u.data, cam), u.head_camera(cam)
            for key, shelf in ((f"{v}", None), (f"{v}/shelf", bay)):
                goal = goal_vector(depth, masks[v], camera, u.goal, shelf=shelf)
                out[key] = goal.tolist()
    finally:
        rig.close()
    return out


def _rebuild_env():
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    # Its own observations are not used: measure_goal renders at the dataset's size.
    return TieredShelfGraspEnv(SimConfig(image_size=16, render_depth=False))


def rebuild_first_frame(env, reader: DatasetReader, episode: int) -> None:
    """Reset ``env`` to ``episode``'s first frame (its scene, its first sub-task as the goal, or
    the target with the blockers put aside for a ``cleared`` demo).

    The datasets do not store object poses; a scene is a pure function of its seed and split
    (docs/world.md), so the reset gives the pose the expert planned from."""
    meta = reader.episodes[episode]
    if meta.get("removed"):
        raise InputError(
            f"{reader.directory}: episode {episode} (seed {meta['seed']}) starts after a real "
            "removal (spacedex collect --removed-fraction); its first frame is not a function "
            "of its seed and cannot be rebuilt"
        )
    start_first_subtask(
        env, int(meta["seed"]), meta.get("split", "train"), meta.get("cleared", False)
    )
    if env.unwrapped.goal != meta["object"]:
        raise InputError(
            f"{reader.directory}: seed {meta['seed']} rebuilt with goal {env.unwrapped.goal!r}, "
            f"episode {episode}'s is {meta['object']!r}: collected with another scene generator"
        )
