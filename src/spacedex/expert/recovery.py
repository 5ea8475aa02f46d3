"""Error-recovery recipe: inject a perturbation into an expert episode, then let it correct.

Three perturbations, as in the paper's recipe:

* ``drop``: mid-lift the hand opens; the expert re-closes from where the object now is
  (it re-enters its close phase, tactile-stopped) and lifts again;
* ``misalign``: the pre-grasp is offset (2-4 cm along the palm normal and up/down) for a few
  steps; the expert then returns to its planned path;
* ``shelf_hit``: before entering, the hand is driven lightly towards the ceiling board's front
  edge (a few joint-space steps up), backs off and the nominal entry resumes.

Which episodes carry one is a deterministic function of the seed and the configured fraction,
so a resumed collection perturbs the same episodes.
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from spacedex.errors import InputError
from spacedex.expert.expert import ScriptedExpert
from spacedex.sim.robot import N_ARM

PERTURBATIONS = ("drop", "misalign", "shelf_hit")


def choose_perturbation(seed: int, fraction: float) -> str | None:
    """Deterministic per seed: about ``fraction`` of seeds get one, types in rotation."""
    if not 0.0 <= fraction <= 1.0:
        raise InputError(f"recovery fraction={fraction!r}; expected a number in [0, 1]")
    u = (zlib.crc32(f"recovery-{seed}".encode()) % 10_000) / 10_000
    if u >= fraction:
        return None
    return PERTURBATIONS[seed % len(PERTURBATIONS)]


@dataclasses.dataclass
class Perturbation:
    kind: str
    step: int | None = None  # control step at which it was injected (set when it happens)


class RecoveringExpert(ScriptedExpert):
    """The scripted expert with one injected perturbation and its correction."""

    def __init__(self, kind: str, cfg=None, rng_seed: int = 0) -> None:
        if kind not in PERTURBATIONS:
            raise InputError(f"perturbation {kind!r}; expected one of {list(PERTURBATIONS)}")
        super().__init__(cfg)
        self.perturbation = Perturbation(kind)
        self._rng = np.random.default_rng(rng_seed)
        self._queue: list[np.ndarray] = []
        self._steps = 0

    def reset(self, env) -> None:
        super().reset(env)
        self.perturbation.step = None
        self._queue = []
        self._steps = 0
        self._done = False

    def _inject(self, nominal: np.ndarray) -> list[np.ndarray]:
        p = self.plan
        kind = self.perturbation.kind
        if kind == "misalign":
            # Offset the arm by a few joint-space IK-free nudges: shift j1 (yaw) and j2 (pitch).
            off = np.zeros(22)
            off[0] = self._rng.choice([-1, 1]) * self._rng.uniform(0.05, 0.09)
            off[1] = self._rng.uniform(-0.05, 0.05)
            bad = [nominal + off * min(1.0, (k + 1) / 4) for k in range(8)]
            back = [nominal + off * (1 - (k + 1) / 6) for k in range(6)]
            return bad + back
        if kind == "shelf_hit":
            off = np.zeros(22)
            off[1] = -0.06  # shoulder pitch back/up: the hand rises towards the ceiling edge
            off[3] = -0.08
            hit = [nominal + off * (k + 1) / 5 for k in range(5)]
            back = [nominal + off * (1 - (k + 1) / 5) for k in range(5)]
            return hit + back
        # drop: open the hand for a few steps at the current arm pose, then re-close.
        opened = nominal.copy()
        opened[N_ARM:] = p.preshape
        return [opened] * 10
        # (the re-grasp happens in _step: phase goes back to "close")

    def _step(self, obs) -> np.ndarray:
        self._steps += 1
        if self._queue:
            a = self._queue.pop(0)
            if not self._queue and self.perturbation.kind == "drop":
                self._restart_close()
            return a
        a = super()._step(obs)
        if self._done:
            return a
        kind = self.perturbation.kind
        trigger = (
            (kind == "misalign" and self.phase == "reach" and self.t == len(self.plan.reach) - 8)
            or (kind == "shelf_hit" and self.phase == "reach" and self.t == self.cfg.transit_steps)
            or (kind == "drop" and self.phase == "lift" and self.t == len(self.plan.lift) // 2)
        )
        if trigger:
            self._done = True
            self.perturbation.step = self._steps - 1
            self._queue = self._inject(a)
            if kind == "drop":
                self._drop_arm = a[:N_ARM].copy()
        return a

    def _restart_close(self) -> None:
        """Re-grasp from the current (lowered) arm pose: open hand, close again, lift again."""
        self.phase = "close"
        self.close_t = 0
        self.stopped[:] = False
        self.hand_target = self.plan.preshape.copy()
        # The arm goes back down to the grasp pose where the object fell back to the board.
        self.arm = self.plan.lift[0][:N_ARM].copy()
