"""The agent's scripted motions: local recovery (re-grasp, back-off) and the place-aside and
retreat around a blocker's removal, all stepped through the agent's own ``_apply``."""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np

from spacedex.agent.config import PLACE_ASIDE_MARK
from spacedex.agent.results import EpisodeOver, Recovery, SubTaskResult
from spacedex.scripted_paths import (
    N_ARM,
    carry_aside,
    home_posture,
    ik_path,
    line_home,
    open_hand,
    pullout_point,
    release_point,
    straight_line,
    with_hand,
)


class MotionsMixin:
    """Scripted motions of :class:`spacedex.agent.core.SpaceDexAgent` (a mixin: they share its
    step counter, last command and shelf guard)."""

    def _recover(
        self, kind: str, i: int, task: Any, res: SubTaskResult, trigger: dict[str, float]
    ) -> None:
        rec = Recovery(kind, i, task.object, self._steps, {k: float(v) for k, v in trigger.items()})
        self._recoveries.append(rec)
        before = self._steps
        final = task.kind == "grasp"
        if kind == "backoff":
            # Reverse the recent arm path (free of the shelf a moment ago); the hand keeps its pose.
            for arm in list(self._arm_history)[::-1]:
                q = self._last_action.copy()
                q[:N_ARM] = arm
                fb = self._apply(q, res, final)
                if fb.done:
                    res.outcome = "ended"
                    rec.steps_used = self._steps - before
                    raise EpisodeOver
        else:
            q = self._last_action.copy()
            q[N_ARM:] = open_hand(len(q))
            q[:N_ARM] = np.asarray(self._robot.observe()["proprio"], np.float64)[:N_ARM]
            try:
                self._move(q, max(self.cfg.regrasp_open_steps, 1), res, final)
            finally:
                rec.steps_used = self._steps - before
        rec.steps_used = self._steps - before
        self._arm_history.clear()

    def _move(self, q_to: np.ndarray, steps: int, res: SubTaskResult, record: bool) -> None:
        """Cosine-blended joint motion from the last command to ``q_to``, in ``steps`` control
        steps or as many more as the shelf guard's rate limit needs."""
        q_from = self._last_action.copy()
        cap = self.cfg.shelf_guard_max_step if self._guard is not None else 0.0
        if cap > 0:
            # A cosine blend peaks at pi/2 times its mean speed. Faster than the cap, the guard
            # clipped it and the move ended short: the place-aside's and the retreat's blends
            # home left the arm up to 3.4 rad from home, where no demo of the target starts.
            jump = float(np.abs(q_to[:N_ARM] - q_from[:N_ARM]).max())
            steps = max(steps, int(np.ceil(0.5 * np.pi * jump / cap - 1e-9)))
        for s in range(1, steps + 1):
            u = 0.5 - 0.5 * np.cos(np.pi * s / steps)
            self._step_to((1 - u) * q_from + u * q_to, res, record)

    def _step_to(self, q: np.ndarray, res: SubTaskResult, record: bool) -> None:
        fb = self._apply(q, res, record)
        if fb.done:
            res.outcome = "ended"
            raise EpisodeOver

    def _place_aside(self, res: SubTaskResult) -> None:
        """Pull the held blocker straight out, swing beside the shelf, release, go home."""
        mark = getattr(self._robot, "mark", None)
        if callable(mark):  # what the blocker's grasp did to the target, apart from the carry
            mark(PLACE_ASIDE_MARK)
        with self._scripted(res, "aside_failed"):
            self._scripted_place_aside(res)

    @contextlib.contextmanager
    def _scripted(self, res: SubTaskResult, outcome: str):
        """A scripted motion: a trial that ends during it is ``outcome``, told apart from the
        policy's own ``failed``; its steps are counted in ``res.scripted_steps``."""
        start = self._steps
        try:
            yield
        except EpisodeOver:
            if res.outcome == "ended":
                res.outcome = outcome
            raise
        finally:
            res.scripted_steps += self._steps - start

    def _scripted_place_aside(self, res: SubTaskResult) -> None:
        cfg, robot = self.cfg, self._robot
        q_now = self._last_action.copy()
        ik = self._shelf.ik()
        pos, rot = ik.site_poses(np.asarray(robot.observe()["proprio"], np.float64))
        out = pullout_point(pos, self._shelf.front_x, cfg.aside_pullout_x)
        release = release_point(cfg.aside_release, pos)
        waypoints = carry_aside(ik, q_now, pos, rot, out, release, cfg.aside_step_m)
        self._follow(waypoints, res)
        opened = with_hand(waypoints[-1], open_hand(len(q_now)))
        self._move(opened, cfg.aside_open_steps, res, record=False)
        home = line_home(ik, opened, cfg.aside_step_m, cfg.aside_turn_home, cfg.line_home_posture)
        self._follow(home, res)
        self._blend_home(res)

    def _blend_home(self, res: SubTaskResult) -> None:
        # A joint blend, not a Cartesian path, so the cap does not apply: capped, trial 69's
        # 2.6 rad blend from another elbow branch would take 41 steps instead of 20.
        home = home_posture(len(self._last_action))
        self._move(home, self.cfg.aside_segment_steps, res, record=False)

    def _retreat(self, res: SubTaskResult) -> None:
        """After an abandoned removal: open the hand where the arm is, pull it straight out of
        the shelf, go home, so the target's grasp starts where its demos start."""
        cfg, robot = self.cfg, self._robot
        measured = np.asarray(robot.observe()["proprio"], np.float64)
        opened = with_hand(measured, open_hand(len(measured)))
        with self._scripted(res, "retreat_failed"):
            self._move(opened, max(cfg.regrasp_open_steps, 1), res, record=False)
            ik = self._shelf.ik()
            pos, rot = ik.site_poses(opened)
            out = pullout_point(pos, self._shelf.front_x, cfg.aside_pullout_x)
            path = ik_path(ik, opened, straight_line(pos, out, cfg.aside_step_m), rot)
            # Always turning: 12 cm out, the fingertips are still at the boards' front
            # edges, and a wrist turned at once struck them (unseen trial 0).
            path += line_home(ik, path[-1], cfg.aside_step_m, True, cfg.line_home_posture)
            self._follow(path, res)
            self._blend_home(res)

    def _follow(self, waypoints: list[np.ndarray], res: SubTaskResult) -> None:
        for q in waypoints:
            self._move_capped(q, res)

    def _move_capped(self, q_to: np.ndarray, res: SubTaskResult) -> None:
        """A straight joint move to ``q_to`` in as many control steps as keep every arm joint
        within ``aside_max_joint_step`` per step (one step if it already is, or with no cap)."""
        q_from, cap = self._last_action.copy(), self.cfg.aside_max_joint_step
        jump = float(np.abs(q_to[:N_ARM] - q_from[:N_ARM]).max())
        steps = max(1, int(np.ceil(jump / cap - 1e-9))) if cap > 0 else 1
        for s in range(1, steps + 1):
            self._step_to(q_from + (q_to - q_from) * (s / steps), res, record=False)
