"""When a blocker's removal is done and when the arm has struck the shelf: from the robot's own
sensing by default, from the simulator's truth only under the named oracle."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from spacedex.agent.config import AgentConfig
from spacedex.agent.oracles import Oracles


class RemovalSignal:
    """A blocker is removed once it is lifted and held: by default the agent's own
    ``RemovalDetector`` (a multi-finger hold with the grasp site risen, from tactile and the
    joints); under oracle ``removal`` the simulator's held event for the object that
    ``locate()`` (the sub-task's view and tracked mask) covers."""

    def __init__(
        self,
        cfg: AgentConfig,
        oracles: Oracles,
        shelf: Any,
        locate: Callable[[], tuple[str, np.ndarray]],
    ) -> None:
        self._oracles, self._locate = oracles, locate
        self._oracle = "removal" in oracles.enabled
        if not self._oracle:
            from spacedex.detectors import RemovalDetector

            self._detector = RemovalDetector(
                lift_m=cfg.removal_lift_m,
                hold_steps=cfg.removal_hold_steps,
                contact_force_n=cfg.contact_force_n,
                min_fingers=cfg.removal_min_fingers,
                grip_effort_nm=cfg.removal_grip_effort_nm or None,
                gap_steps=cfg.removal_gap_steps,
                site_height=shelf.site_height,
            )

    def update(self, obs: dict[str, Any]) -> bool:
        if self._oracle:
            return bool(self._oracles.get("removal", "the held event", *self._locate()))
        return bool(self._detector.update(obs["tactile"], obs["proprio"], obs.get("effort")))


class CollisionSignal:
    """The arm pressing on the shelf: by default from the joint efforts against what the
    commanded motion needs (``EffortCollisionDetector``); under oracle ``contact`` from the
    exact robot-shelf contact force (``CollisionDetector``)."""

    def __init__(self, cfg: AgentConfig, oracles: Oracles) -> None:
        self._oracles = oracles
        self._oracle = "contact" in oracles.enabled
        self._force = 0.0
        if self._oracle:
            from spacedex.detectors import OracleCollisionDetector

            self._detector: Any = OracleCollisionDetector(
                cfg.backoff_force_n, cfg.contact_persist_steps
            )
        else:
            from spacedex.detectors import EffortCollisionDetector

            self._detector = EffortCollisionDetector(
                threshold=cfg.backoff_push_n,
                persist_steps=cfg.backoff_push_steps,
                touch_threshold=cfg.backoff_touch_push_n,
                contact_force_n=cfg.contact_force_n,
            )

    def update(self, obs: dict[str, Any], command: np.ndarray) -> bool:
        if self._oracle:
            self._force, touching = self._oracles.get("contact", "the shelf contact force")
            return bool(self._detector.update(self._force, ("shelf_contact",) if touching else ()))
        return bool(
            self._detector.update(
                obs["effort"], command, obs["proprio"], obs.get("qvel"), obs["tactile"]
            )
        )

    def trigger(self) -> dict[str, float]:
        """What fired, for the recovery log."""
        if self._oracle:
            return {"shelf_force": float(self._force)}
        return {k: float(v) for k, v in self._detector.trigger().items()}

    def reset(self) -> None:
        self._detector.reset()
