"""Each episode's goal vector (``spacedex.perception.goal``), for policies that are told it.

A dataset stores images, masks and joints, not depth. A scene is a pure function of its seed
and split (docs/world.md), so the goal vector of an episode's first frame is measured on the
rebuilt scene: the depth image of the episode's training view, the mask stored in the dataset
for that view (what the policy sees), and the goal's name. The vectors are kept in
``DIR/goal_vectors.json`` by (episode, view, seed) and only missing ones are measured; a key
ending in ``/shelf`` holds a vector with the ``SHELF_FIELDS`` appended to the ``goal_fields``.
A demo that starts after a real removal (``removed``) cannot be rebuilt from its seed: its
vectors were measured while it was collected and are stored with the episode. A DAgger
correction (``takeover``) starts where its policy failed; its vector is the one that policy was
told, measured on the rebuilt first frame with the goal's rendered mask there.

``inputs="perceived"`` measures the vector as the agent does at run time instead: the learned
segmenter's mask from the box around the stored mask (the box the ``sim`` planner gives), on
depth through the default depth sensor model. Keys end in ``/perceived``.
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
# "exact": the renderer's mask and exact depth (what the demos record); "perceived": the
# learned segmenter's mask and sensed depth (what the agent measures at run time).
GOAL_INPUTS = ("exact", "perceived")
_PERCEIVED_NOISE = 0x60A1  # salt of the sensor noise drawn for a perceived goal vector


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
    inputs: str = "exact",
) -> np.ndarray:
    """(len(episodes), goal_dim(shelf)) float32: the goal vector of each episode's first frame
    in its view ``views[k]`` (an index of HEAD_CAMERAS), with the shelf fields if ``shelf``,
    measured from ``inputs`` (one of GOAL_INPUTS)."""
    from tqdm import tqdm

    from spacedex.perception.goal import GOAL_DIM

    if inputs not in GOAL_INPUTS:
        raise InputError(f"goal inputs {inputs!r}; expected one of {list(GOAL_INPUTS)}")
    if inputs == "perceived" and shelf:
        raise InputError("perceived goal vectors have no shelf fields (they need the exact shelf)")
    r = reader if isinstance(reader, DatasetReader) else DatasetReader(reader)
    path = r.directory / GOALS_NAME
    known = _load(path)
    suffix = "/shelf" if shelf else "/perceived" if inputs == "perceived" else ""

    def key(e: int, v: int) -> str:  # the seed too: a recollected dataset misses the cache
        start = "/start" if "takeover" in r.episodes[int(e)] else ""
        return f"{int(e)}/{int(v)}/{r.episodes[int(e)]['seed']}{start}{suffix}"

    for e, v in zip(episodes, views, strict=True):
        stored = r.episodes[int(e)].get("goal_vectors")
        if stored is None:
            continue
        name = f"{int(v)}{suffix}"
        if name not in stored:
            raise InputError(f"{r.directory}: episode {int(e)} (a demo after a real removal) stores no goal vector {name!r} for head view {int(v)}: its first frame shows no goal there, or it was collected before such vectors were stored")  # fmt: skip
        known[key(e, v)] = stored[name]
    todo = [(e, v) for e, v in zip(episodes, views, strict=True) if key(e, v) not in known]
    if todo:
        env = _rebuild_env()
        segmenter = perceived_segmenter() if inputs == "perceived" else None
        try:
            for i, (e, v) in enumerate(
                tqdm(todo, desc="goal vectors", unit="ep", disable=not progress), 1
            ):
                rebuild_first_frame(env, r, int(e))
                if "takeover" in r.episodes[int(e)]:
                    # A DAgger correction starts where its policy failed, often with the hand
                    # over the goal; its goal is the one that policy was told, measured when
                    # the sub-task began (the rebuilt first frame), as the agent keeps it.
                    mask = goal_segmentation(env, int(v), r.image_size)
                else:
                    mask = r.read("head_mask", (r.episode_range(int(e))[0], int(v)), int(e))
                if segmenter is None:
                    goal = measure_goal(env, int(v), r.image_size, mask, shelf=shelf)
                else:
                    goal = perceived_goal(env, int(v), r.image_size, mask, segmenter)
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


def goal_segmentation(env, view: int, size: int) -> np.ndarray:
    """(size, size) bool: ``env``'s current goal in head view ``view``, rendered now."""
    from spacedex.sim.cameras import CameraRig
    from spacedex.sim.config import HEAD_CAMERAS

    u = getattr(env, "unwrapped", env)
    rig = CameraRig(u.model, size, u.world.seg_lookup)
    try:
        return rig.segmentation(u.data, HEAD_CAMERAS[view]) == u.goal_index
    finally:
        rig.close()


def perceived_segmenter():
    """The default learned segmenter (``MaskConfig().learned_model``), as the agent loads it."""
    from spacedex.perception.config import MaskConfig
    from spacedex.perception.segmentation import make_segmenter

    return make_segmenter(MaskConfig(segmenter="learned"))


def perceived_goal(env, view: int, size: int, prompt: np.ndarray, segmenter) -> np.ndarray:
    """The goal vector of ``env``'s current goal in head view ``view`` as the agent measures
    it: ``segmenter``'s mask from the box around ``prompt`` (the goal's mask, so the box the
    ``sim`` planner gives) on the view's RGB, on the rendered depth through the env's depth
    sensor model (noise drawn from the scene's seed and the view), at ``size`` pixels. When
    the segmenter's mask is empty or the sensor leaves none of its pixels valid, the vector of
    the prompt mask on the exact depth (the agent would have ended the sub-task instead)."""
    from spacedex.sim.cameras import CameraRig
    from spacedex.sim.config import HEAD_CAMERAS

    u = getattr(env, "unwrapped", env)
    cam = HEAD_CAMERAS[view]
    rig = CameraRig(u.model, size, u.world.seg_lookup)
    try:
        rgb, depth = rig.rgb(u.data, cam).copy(), rig.depth(u.data, cam).copy()
    finally:
        rig.close()
    return _perceived_vector(u, view, rgb, depth, prompt, segmenter)


def _perceived_vector(u, view: int, rgb, depth, prompt, segmenter) -> np.ndarray:
    """:func:`perceived_goal` on the view's rendered ``rgb`` and exact ``depth``."""
    from spacedex.perception.depth import NoValidDepth
    from spacedex.perception.goal import goal_vector
    from spacedex.perception.masks import mask_box
    from spacedex.sim.config import HEAD_CAMERAS
    from spacedex.sim.depth_sensor import sense_depth

    cam, box = HEAD_CAMERAS[view], mask_box(prompt)
    if box is None:
        raise InputError(
            f"goal {u.goal!r} has an empty mask in head view {view}: no box to segment"
        )
    rng = np.random.default_rng([_PERCEIVED_NOISE, int(u.world.scene.seed), view])
    sensed = sense_depth(depth, float(u.model.camera(cam).fovy[0]), u.cfg.depth_sensor, rng)
    mask = np.asarray(segmenter.segment(rgb, box), bool)
    try:
        if mask.any():
            return goal_vector(sensed, mask, u.head_camera(cam), u.goal)
    except NoValidDepth:
        pass
    return goal_vector(depth, np.asarray(prompt, bool), u.head_camera(cam), u.goal)


def first_frame_goals(env, masks: np.ndarray) -> dict[str, list[float]]:
    """The goal vector of ``env``'s goal now in each head view where its mask shows it, with
    (key ``"v/shelf"``) and without (``"v"``) the shelf fields, on depth at the masks' size,
    and as the agent perceives it (``"v/perceived"``, :func:`perceived_goal`); ``masks``
    (views, H, W) as observed. For an episode's meta where its first frame cannot be
    rebuilt."""
    from spacedex.perception.goal import goal_vector
    from spacedex.sim.cameras import CameraRig
    from spacedex.sim.config import HEAD_CAMERAS

    u = getattr(env, "unwrapped", env)
    masks = np.asarray(masks)
    bay = (u.world.scene.shelf_variant, float(u.cfg.shelf_front_x))
    rig = CameraRig(u.model, masks.shape[-1], u.world.seg_lookup)
    segmenter = perceived_segmenter()
    out: dict[str, list[float]] = {}
    seen: dict[str, list[float]] = {}
    try:
        for v, cam in enumerate(HEAD_CAMERAS):
            if not masks[v].any():
                continue
            depth, camera = rig.depth(u.data, cam).copy(), u.head_camera(cam)
            for key, shelf in ((f"{v}", None), (f"{v}/shelf", bay)):
                goal = goal_vector(depth, masks[v], camera, u.goal, shelf=shelf)
                out[key] = goal.tolist()
            rgb = rig.rgb(u.data, cam).copy()
            seen[f"{v}/perceived"] = _perceived_vector(u, v, rgb, depth, masks[v], segmenter).tolist()  # fmt: skip
    finally:
        rig.close()
    return {**out, **seen}  # the exact vectors first, as stored before the perceived ones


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
