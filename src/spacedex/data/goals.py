"""Each episode's goal vector (``spacedex.perception.goal``), for policies that are told it.

A dataset stores images, masks and joints, not depth. A scene is a pure function of its seed
and split (docs/world.md), so the goal vector of an episode's first frame is measured on the
rebuilt scene: the depth image of the episode's training view, the mask stored in the dataset
for that view (what the policy sees), and the goal's name. The vectors are kept in
``DIR/goal_vectors.json`` by (episode, view) and only missing ones are measured.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from spacedex.data.reader import DatasetReader
from spacedex.errors import InputError
from spacedex.io import atomic_write_json

GOALS_NAME = "goal_vectors.json"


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
) -> np.ndarray:
    """(len(episodes), GOAL_DIM) float32: the goal vector of each episode's first frame in
    its view ``views[k]`` (an index of HEAD_CAMERAS)."""
    from tqdm import tqdm

    from spacedex.perception.goal import GOAL_DIM, goal_vector

    r = reader if isinstance(reader, DatasetReader) else DatasetReader(reader)
    path = r.directory / GOALS_NAME
    known = _load(path)
    key = lambda e, v: f"{int(e)}/{int(v)}"  # noqa: E731
    todo = [(e, v) for e, v in zip(episodes, views, strict=True) if key(e, v) not in known]
    if todo:
        env = _rebuild_env(r.image_size)
        try:
            for e, v in tqdm(todo, desc="goal vectors", unit="ep", disable=not progress):
                depth, camera, name = _first_frame_depth(env, r, int(e), int(v))
                mask = r.read("head_mask", (r.episode_range(int(e))[0], int(v)), int(e))
                known[key(e, v)] = goal_vector(depth, mask, camera, name).tolist()
        finally:
            env.close()
        atomic_write_json(path, {"goal_fields": GOAL_DIM, "goals": known})
    return np.asarray([known[key(e, v)] for e, v in zip(episodes, views, strict=True)], np.float32)


def _rebuild_env(image_size: int):
    from spacedex.sim.config import SimConfig
    from spacedex.sim.env import TieredShelfGraspEnv

    return TieredShelfGraspEnv(SimConfig(image_size=image_size, render_segmentation=False))


def _first_frame_depth(env, reader: DatasetReader, episode: int, view: int):
    """(depth (H, W), HeadCamera, goal name) of ``episode``'s rebuilt first frame."""
    from spacedex.expert.collect import start_first_subtask
    from spacedex.sim.config import HEAD_CAMERAS

    meta = reader.episodes[episode]
    obs = start_first_subtask(env, int(meta["seed"]), meta.get("split", "train"))
    u = env.unwrapped
    if u.goal != meta["object"]:
        raise InputError(
            f"{reader.directory}: seed {meta['seed']} rebuilt with goal {u.goal!r}, episode "
            f"{episode}'s is {meta['object']!r}: collected with another scene generator"
        )
    return obs["head_depth"][view], u.head_camera(HEAD_CAMERAS[view]), u.goal
