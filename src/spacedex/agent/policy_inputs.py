"""What the agent's controller is given: the tracked mask of each sub-task's object (its feed
started from a planner box), the goal vector measured under it, and each chunk's request to
the policy, all from the robot's own sensing unless an oracle is named."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from spacedex.agent.masks import MaskFeed
from spacedex.agent.results import SubTaskResult
from spacedex.data.schema import HEAD_VIEWS
from spacedex.errors import InputError


class PolicyInputsMixin:
    """Mask, goal and policy-request assembly of :class:`spacedex.agent.core.SpaceDexAgent` (a
    mixin: they share its robot, oracles, chunk counter and frame history)."""

    def _start_tracker(self, task: Any, view_index: int) -> MaskFeed | None:
        seg_fn = None
        masks = self.planner.cfg.masks
        if "masks" in self.cfg.oracles:
            # As oracle "depth" swaps in the exact depth, oracle "masks" swaps in the renderer's
            # segmentation for the agent's own segmenter and tracker.
            masks = masks.override(segmenter="sim", tracker="sim")
        if "sim" in (masks.segmenter, masks.tracker):
            oracles, view = self._oracles, task.view

            def seg_fn() -> np.ndarray:
                return oracles.get("masks", "the renderer's segmentation", view)

        feed = MaskFeed(masks, seg_fn, self._robot, view_index)
        try:
            feed.start(task.box)
        except InputError:
            return None  # the box no longer covers the object (moved, hidden): nothing to track
        return feed

    def _measure_goal(self, tracker: MaskFeed, task: Any, res: SubTaskResult) -> np.ndarray | None:
        """The goal vector of the tracker's first mask on the view's sensed depth (oracle
        "depth": the renderer's exact depth) and the robot's camera calibration; None when
        the mask is empty or none of its pixels has a valid depth (the reason in
        ``res.error``)."""
        from spacedex.perception.depth import NoValidDepth
        from spacedex.perception.goal import goal_vector

        shelf = None
        if self.goal_shelf:
            shelf = (self._shelf.exact, self._shelf.front_x)
        if not np.asarray(tracker.mask).any():
            return None
        if "depth" in self._oracles.enabled:
            depth = self._oracles.get("depth", "the renderer's exact depth", task.view)
        else:
            depth = self._robot.observe()["head_depth"][HEAD_VIEWS.index(task.view)]
        camera = getattr(self._robot, "camera", None)
        if not callable(camera):
            raise InputError(
                f"{type(self._robot).__name__} has no camera(view): a goal-vector controller "
                "needs the head cameras' calibration (RobotInterface.camera)"
            )
        try:
            return goal_vector(depth, tracker.mask, camera(task.view), task.object, shelf=shelf)
        except NoValidDepth as e:  # the sensor measured nothing under the mask: as if lost
            res.error = str(e)
            return None

    def _controller_mask(self, mask: np.ndarray) -> np.ndarray:
        """The tracked mask as the controller is shown it (``cfg.controller_mask``)."""
        from spacedex.perception.masks import controller_mask

        mode = self.cfg.controller_mask
        if mode == "tracked":
            return mask
        rng = np.random.default_rng((self.cfg.policy_seed, self._seed, self._chunks_total))
        return controller_mask(mask, mode, rng, self.cfg.controller_mask_noise_px)

    def _predict(self, tracker: MaskFeed, view_index: int, task: Any) -> np.ndarray:
        chunk, seconds = self._policy_chunk(self._policy_request(tracker, view_index, task))
        self._policy_s += seconds
        return chunk

    def _policy_request(
        self, tracker: MaskFeed, view_index: int, task: Any
    ) -> tuple[dict[str, Any], int | None]:
        """The policy's input now and its sampling seed (counts one chunk)."""
        obs = self._robot.observe()
        head_mask = np.zeros(np.asarray(obs["head_rgb"]).shape[:3], np.uint8)
        head_mask[view_index] = self._controller_mask(tracker.mask)
        frame = {
            "head_rgb": obs["head_rgb"],
            "head_mask": head_mask,
            "wrist_rgb": obs["wrist_rgb"],
            "tactile": np.asarray(obs["tactile"], np.float32),
            "proprio": np.asarray(obs["proprio"], np.float32),
        }
        if self.needs_goal:
            frame["goal"] = self._goal
        self._frames.append(frame)
        if self.n_obs_steps > 1:
            frames = list(self._frames)
            frames = [frames[0]] * (self.n_obs_steps - len(frames)) + frames  # pad oldest
            pobs = {k: np.stack([f[k] for f in frames]) for k in frame}
        else:
            pobs = dict(frame)
        pobs["view"] = view_index
        pobs["instruction"] = task.instruction or f"grasp the {task.object}"
        seed = None
        if self._takes_seed and not self.stepwise:
            seed = (self.cfg.policy_seed * 1_000_003 + self._seed * 7919 + self._chunks_total) % (
                2**31 - 1
            )
        self._chunks_total += 1
        return pobs, seed

    def _policy_chunk(self, request: tuple[dict[str, Any], int | None]) -> tuple[np.ndarray, float]:
        """(chunk (H, A), seconds) for a ``_policy_request``; touches no agent state, so it
        may run in another thread (async_chunks)."""
        pobs, seed = request
        t0 = time.perf_counter()
        if self.stepwise:
            chunk = np.asarray(self.policy.act(pobs))[None]
        elif seed is not None:
            chunk = self.policy.predict_chunk(pobs, seed=seed)
        else:
            chunk = self.policy.predict_chunk(pobs)
        seconds = time.perf_counter() - t0
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 2 or chunk.shape[1] != len(self._last_action) or len(chunk) == 0:
            raise InputError(
                f"policy returned a chunk of shape {chunk.shape}; expected (H, {len(self._last_action)})"
            )
        return chunk, seconds
