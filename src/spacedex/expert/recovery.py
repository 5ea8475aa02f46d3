"""Error-recovery recipe: one perturbation injected into an expert episode, then a re-plan.

:class:`RecoveryWrapper` wraps any expert with the ``reset(env)`` / ``act(obs)`` / ``phase``
interface (the scripted ``SideGrasp``). It passes the expert's commands through until the
trigger phase, replaces them for a few control steps with the perturbation, then calls
``expert.reset(env)`` so the expert plans again from wherever the robot and object now are:
that re-planned motion is the correction the recovery demo teaches.

* ``drop``: a few steps into "lift" the hand is commanded open (arm held) for ``drop_steps``;
  the object falls back and the expert re-grasps it from where it lies.
* ``misalign``: a few steps into "enter"/"approach" the grasp site is pushed sideways (2-4 cm,
  either side) and up (0-2 cm) over ``misalign_steps``; the expert re-plans from the offset.
* ``shelf_hit``: in "glide" or "transit", as the hand comes down past the height of the target
  layer's ceiling board, it is driven forward towards that board's front edge, held there, and
  backed off along the same path.

Arm offsets are Cartesian moves of the grasp site mapped to joint targets through the site
Jacobian (damped least squares, hand orientation held), added to the expert's last command.
Which episodes carry a perturbation, and its random parameters, are deterministic per seed, so
a resumed collection perturbs the same episodes in the same way.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Generator

import mujoco
import numpy as np

from spacedex.errors import InputError
from spacedex.sim.robot import N_ARM, home_qpos

PERTURBATIONS = ("drop", "misalign", "shelf_hit")
TRIGGER_PHASES = {
    "drop": ("lift",),
    "misalign": ("enter", "approach"),
    "shelf_hit": ("glide", "transit"),
}


def choose_perturbation(seed: int, fraction: float) -> str | None:
    """Deterministic per seed: about ``fraction`` of seeds get one, types in rotation."""
    if not 0.0 <= fraction <= 1.0:
        raise InputError(f"recovery fraction={fraction!r}; expected a number in [0, 1]")
    u = (zlib.crc32(f"recovery-{seed}".encode()) % 10_000) / 10_000
    if u >= fraction:
        return None
    return PERTURBATIONS[seed % len(PERTURBATIONS)]


@dataclasses.dataclass(frozen=True)
class RecoveryConfig:
    drop_after: int = 6  # control steps into the trigger phase(s) before injecting
    misalign_after: int = 4
    shelf_hit_after: int = 2
    drop_steps: int = 10  # hand commanded open
    misalign_steps: int = 6  # ramp to the offset
    misalign_lateral_m: tuple[float, float] = (0.02, 0.04)
    misalign_up_m: tuple[float, float] = (0.0, 0.02)
    shelf_hit_step_m: float = 0.006  # creep per control step towards the edge
    shelf_hit_hold: int = 3
    shelf_hit_gap_m: float = 0.005  # the creep stops this close to the shelf
    shelf_hit_max_m: float = 0.15  # cap on the displacement towards the edge
    shelf_hit_outside_m: float = 0.0  # goal of the creep: grasp site this far before the edge
    # Injected when the descending hand passes the ceiling board's height (within this).
    shelf_hit_near_m: float = 0.04
    settle_steps: int = 2  # offset held before the re-plan
    damping: float = 0.05


@dataclasses.dataclass
class Perturbation:
    kind: str
    step: int | None = None  # control step at which it was injected (set when it happens)
    params: dict = dataclasses.field(default_factory=dict)


class RecoveryWrapper:
    """An expert with one injected perturbation and a re-plan after it.

    ``phase`` is ``"perturb"`` while the injected commands run, otherwise the expert's phase.
    """

    def __init__(self, expert, kind: str, rng_seed: int = 0, cfg: RecoveryConfig | None = None):
        if kind not in PERTURBATIONS:
            raise InputError(f"perturbation {kind!r}; expected one of {list(PERTURBATIONS)}")
        self.expert = expert
        self.cfg = cfg or RecoveryConfig()
        self.perturbation = Perturbation(kind)
        self._rng_seed = rng_seed
        self._env = None
        self._script: Generator[np.ndarray, dict, None] | None = None

    @property
    def phase(self) -> str:
        return "perturb" if self._script is not None else self.expert.phase

    def reset(self, env) -> None:
        self._env = env
        self.expert.reset(env)
        self.perturbation = Perturbation(self.perturbation.kind)
        self._rng = np.random.default_rng(self._rng_seed)
        self._t = 0
        self._phase_steps = 0
        self._last_phase: str | None = None
        self._script = None
        self._shelf_geoms = None

    def act(self, obs: dict) -> np.ndarray:
        if self._env is None:
            raise RuntimeError("call reset(env) before act(obs)")
        t, self._t = self._t, self._t + 1
        if self._script is not None:
            try:
                return self._script.send(obs)
            except StopIteration:
                self._script = None
                self.expert.reset(self._env)  # the correction: plan again from here
        a = np.asarray(self.expert.act(obs), np.float32)
        if self.perturbation.step is not None:
            return a
        phase = self.expert.phase
        kind = self.perturbation.kind
        triggers = TRIGGER_PHASES[kind]
        if phase in triggers:
            # misalign counts "enter" and "approach" together: a short entry still triggers.
            self._phase_steps = self._phase_steps + 1 if self._last_phase in triggers else 1
        self._last_phase = phase
        after = getattr(self.cfg, f"{kind}_after")
        if phase in triggers and self._phase_steps > after and self._ready(kind):
            self.perturbation.step = t
            self._script = getattr(self, f"_{kind}")(a)
            return next(self._script)
        return a

    def _ready(self, kind: str) -> bool:
        if kind != "shelf_hit":
            return True
        site_z = self._env.unwrapped.data.site_xpos[self._env.unwrapped.world.robot.grasp_site][2]
        return abs(site_z - self._edge_z()) < self.cfg.shelf_hit_near_m

    def _edge_z(self) -> float:
        env = self._env.unwrapped
        layer = env.world.scene.objects[env.goal_index].layer
        return env.world.shelf.layer(layer).ceiling_bottom_z

    # -- perturbations (generators: yield a command, receive the next observation) ------------
    def _drop(self, a: np.ndarray) -> Generator[np.ndarray, dict, None]:
        cmd = a.copy()
        cmd[N_ARM:] = home_qpos()[N_ARM:]  # the hand's open home shape
        self.perturbation.params = {"open_steps": self.cfg.drop_steps}
        for _ in range(self.cfg.drop_steps):
            yield cmd.astype(np.float32)

    def _misalign(self, a: np.ndarray) -> Generator[np.ndarray, dict, None]:
        c, rng = self.cfg, self._rng
        lateral = float(rng.choice([-1.0, 1.0]) * rng.uniform(*c.misalign_lateral_m))
        up = float(rng.uniform(*c.misalign_up_m))
        self.perturbation.params = {"dy_m": round(lateral, 4), "dz_m": round(up, 4)}
        yield from self._cartesian_path(a, np.array([0.0, lateral, up]), c.misalign_steps)

    def _shelf_hit(self, a: np.ndarray) -> Generator[np.ndarray, dict, None]:
        """Creep towards the edge until the robot touches the shelf (a light hit, well below
        the env's collision force), hold, then back off by the distance travelled."""
        c, env = self.cfg, self._env.unwrapped
        site = env.data.site_xpos[env.world.robot.grasp_site].copy()
        goal = np.array([env.cfg.shelf_front_x - c.shelf_hit_outside_m, site[1], self._edge_z()])
        delta = goal - site
        norm = float(np.linalg.norm(delta))
        if norm > c.shelf_hit_max_m:
            delta *= c.shelf_hit_max_m / norm
            norm = c.shelf_hit_max_m
        n = max(1, int(np.ceil(norm / c.shelf_hit_step_m)))
        cmd = np.asarray(a, np.float64).copy()
        moved, touched = 0, False
        for _ in range(n):
            cmd[:N_ARM] += self._joint_step(delta / n)
            moved += 1
            yield cmd.astype(np.float32)
            if self._touches_shelf():
                touched = True
                break
        self.perturbation.params = {
            "towards": [round(float(v), 3) for v in goal],
            "reached_edge": touched,
            "travel_m": round(norm * moved / n, 4),
        }
        for _ in range(c.shelf_hit_hold):
            yield cmd.astype(np.float32)
        for _ in range(moved):
            cmd[:N_ARM] -= self._joint_step(delta / n)
            yield cmd.astype(np.float32)

    def _touches_shelf(self) -> bool:
        """Robot within ``shelf_hit_gap_m`` of a shelf geom: stop before the servo's lag
        turns the touch into a collision."""
        env = self._env.unwrapped
        m, d = env.model, env.data
        if self._shelf_geoms is None:
            self._shelf_geoms = [int(g) for g in env.world.shelf_geoms]
            self._robot_geoms = env.world.robot.geoms.tolist()
        gap = self.cfg.shelf_hit_gap_m
        fromto = np.zeros(6)
        for g1 in self._robot_geoms:
            for g2 in self._shelf_geoms:
                if mujoco.mj_geomDistance(m, d, g1, g2, gap, fromto) < gap:
                    return True
        return False

    def _cartesian_path(
        self, cmd: np.ndarray, delta: np.ndarray, steps: int, hold: int | None = None
    ) -> Generator[np.ndarray, dict, np.ndarray]:
        """Move the commanded grasp site by ``delta`` (m) in ``steps`` equal increments, each
        mapped to arm joints through the Jacobian at the current state; then hold."""
        cmd = np.asarray(cmd, np.float64).copy()
        for _ in range(steps):
            cmd[:N_ARM] += self._joint_step(delta / steps)
            yield cmd.astype(np.float32)
        for _ in range(self.cfg.settle_steps if hold is None else hold):
            yield cmd.astype(np.float32)
        return cmd

    def _joint_step(self, dx: np.ndarray) -> np.ndarray:
        env = self._env.unwrapped
        m, d, robot = env.model, env.data, env.world.robot
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, robot.grasp_site)
        cols = robot.qvel[:N_ARM]
        jac = np.vstack([jp[:, cols], jr[:, cols]])
        err = np.concatenate([dx, np.zeros(3)])  # zero angular velocity: keep the hand level
        lam2 = self.cfg.damping**2
        return jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), err)
