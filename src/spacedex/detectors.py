"""The agent's local-recovery triggers, from what a real robot measures: a slip from the
fingertip forces, a shelf collision from the contact-force signal."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class SlipDetector:
    """Force collapse while held, from the reduced (5,) fingertip forces.

    ``update`` returns True on the step a slip is detected, then starts over (a new hold must
    form before the next slip can fire).
    """

    def __init__(
        self, contact_force_n: float, min_fingers: int, min_steps: int, drop_ratio: float
    ) -> None:
        self.contact_force_n, self.min_fingers = contact_force_n, min_fingers
        self.min_steps, self.drop_ratio = min_steps, drop_ratio
        self.slip_peak = self.slip_total = 0.0
        self.fingers = 0  # fingertips in contact at the last update
        self.reset()

    def reset(self) -> None:
        self.hold_run = 0  # consecutive steps with a multi-finger contact
        self.held = False
        self.peak = 0.0  # largest total force during the current hold

    def update(self, tactile: np.ndarray) -> bool:
        f = np.asarray(tactile, dtype=float).reshape(-1)
        total = float(f.sum())
        fingers = self.fingers = int((f > self.contact_force_n).sum())
        if fingers >= self.min_fingers:
            self.hold_run += 1
            if self.hold_run >= self.min_steps:
                self.held = True
        else:
            self.hold_run = 0
        if self.held:
            self.peak = max(self.peak, total)
            if total < self.drop_ratio * self.peak:
                self.slip_peak, self.slip_total = self.peak, total  # kept for the log
                self.reset()
                return True
        return False


class CollisionDetector:
    """Arm-shelf contact from the robot's force signal: too hard, or too long."""

    def __init__(self, force_n: float, persist_steps: int) -> None:
        self.force_n, self.persist_steps = force_n, persist_steps
        self.reset()

    def reset(self) -> None:
        self.run = 0
        self.peak = 0.0

    def update(self, shelf_force: float, events: Sequence[str] = ()) -> bool:
        touching = shelf_force > 0.0 or "shelf_contact" in events
        self.run = self.run + 1 if touching else 0
        self.peak = max(self.peak, float(shelf_force)) if touching else 0.0
        if (touching and shelf_force >= self.force_n) or self.run >= self.persist_steps:
            self.reset()
            return True
        return False
