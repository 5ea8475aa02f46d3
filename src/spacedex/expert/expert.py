"""The scripted expert: prior-guided reach into the shelf, tactile-stopped closing, lift.

It knows what an operator knows (the shelf's layout, where the other objects stand) plus the
target's ground-truth pose. On ``reset`` it ranks the target's grasp priors in the world (approach
through the open front, hand clear of boards, walls and other objects), and plans joint
waypoints with shelf-aware IK: home -> a ready pose in front of the layer (elbow out to the side,
forearm level under the ceiling board) -> straight in, the palm 2 cm off the object's side ->
onto the side. Closing is reactive: every finger flexes until its reduced tactile signal passes
a threshold (lower for deformables), then squeezes a little more. Then it lifts straight up.

As a policy it answers ``predict_chunk(obs) -> (32, 22)`` joint targets (the open-loop
continuation of its plan from ``obs``) and ``act(obs) -> (22,)`` (receding horizon: one step).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from spacedex.errors import InputError
from spacedex.expert import hand as hand_lib
from spacedex.expert.ik import ArmIK, ready_pose, solve_path
from spacedex.expert.priors import MODE_NAMES, load_priors
from spacedex.sim.robot import N_ARM, home_qpos

CHUNK = 32


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    n_prior_samples: int = 400
    max_ik_candidates: int = 6
    max_world_azimuth: float = 0.5  # rad, fingers' heading off +x
    pre_grasp_offset: float = 0.025  # m, palm off the object's side before the last move
    transit_steps: int = 30
    entry_step_m: float = 0.03
    steps_per_waypoint: int = 2
    close_steps: int = 14  # control steps from pre-shape to the fully closed mode shape
    max_close_steps: int = 24
    contact_threshold_n: float = 0.8
    deformable_threshold_n: float = 0.3
    squeeze_rad: float = 0.35
    deformable_squeeze_rad: float = 0.12
    lift_m: float = 0.065
    lift_steps: int = 16
    hold_steps: int = 40


@dataclasses.dataclass
class _Plan:
    reach: list[np.ndarray]  # joint targets up to the grasp pose, hand in pre-shape
    lift: list[np.ndarray]  # arm targets of the lift (hand joints replaced by the grip)
    preshape: np.ndarray
    closed: np.ndarray
    mode: str
    candidate: int


class PlanningError(InputError):
    """No grasp candidate of the target could be reached in this scene."""


def _world_pose(env) -> np.ndarray:
    w = env.unwrapped.world
    d = env.unwrapped.data
    b = w.object_body_ids[0]
    t = np.eye(4)
    t[:3, :3] = d.xmat[b].reshape(3, 3)
    t[:3, 3] = d.xpos[b]
    return t


def _clear_of_scene(env, points: np.ndarray, margin: float) -> bool:
    """Points (world) keep ``margin`` from the target's layer boards, walls/divider and every
    other object's (yaw-rotated) bounding box."""
    w = env.unwrapped.world
    lay = w.shelf.layer(w.scene.objects[0].layer)
    z = points[:, 2]
    if (z < lay.board_top_z + margin).any() or (z > lay.ceiling_bottom_z - margin).any():
        return False
    inside = points[:, 0] > w.shelf.layer(1).interior.x_min - 0.01
    ys = points[inside, 1]
    if True:  # compartments (walls and the divider)
        ok_y = np.zeros(len(ys), bool)
        for c in lay.compartments:
            ok_y |= (ys > c.y_min + margin) & (ys < c.y_max - margin)
        if not ok_y.all():
            return False
    if (points[:, 0] > lay.interior.x_max - margin).any():
        return False
    d = env.unwrapped.data
    for i, o in enumerate(w.scene.objects[1:], start=1):
        b = w.object_body_ids[i]
        rot = d.xmat[b].reshape(3, 3)
        local = (points - d.xpos[b]) @ rot
        half = np.asarray(o.extents) / 2 + margin
        if (np.abs(local) < half).all(axis=1).any():
            return False
    return True


class ScriptedExpert:
    """Pluggable scripted policy: ``reset(env)``, ``predict_chunk(obs)``, ``act(obs)``."""

    def __init__(self, cfg: ExpertConfig | None = None) -> None:
        self.cfg = cfg or ExpertConfig()
        self.plan: _Plan | None = None
        self._env = None

    # -- planning ------------------------------------------------------------------------------

    def reset(self, env) -> None:
        self._env = env.unwrapped
        self.plan = self._make_plan(self._env)
        self.phase = "reach"
        self.t = 0
        self.hand_target = self.plan.preshape.copy()
        self.stopped = np.zeros(5, bool)
        self.grip = None
        self.close_t = 0

    def _ranked_candidates(self, env) -> list[tuple[int, np.ndarray, float]]:
        w = env.world
        target = w.scene.objects[0]
        priors = load_priors(target.key, self.cfg.n_prior_samples)
        t_wo = _world_pose(env)
        out = []
        for i in range(len(priors)):
            site = t_wo @ priors.site_pose[i]
            fingers = site[:3, 2]
            heading = np.arctan2(fingers[1], fingers[0])
            if abs(heading) > self.cfg.max_world_azimuth or fingers[2] > 0.2:
                continue
            hand_w = t_wo @ priors.hand_pose[i]
            pts = hand_lib.hand_volume_points(priors.preshape[i]) @ hand_w[:3, :3].T + hand_w[:3, 3]
            # Pre-grasp: palm backed off its normal; entry: slid back along the fingers.
            back = -hand_w[:3, 0] * self.cfg.pre_grasp_offset
            sweep = [pts + back]
            sweep += [pts + back - fingers * s for s in np.arange(0.03, 0.3, 0.03)]
            if not _clear_of_scene(env, pts, 0.004):
                continue
            if not all(_clear_of_scene_partial(env, p) for p in sweep):
                continue
            out.append((i, site, float(priors.quality[i])))
        out.sort(key=lambda r: -r[2])
        return out

    def _make_plan(self, env) -> _Plan:
        cfg = self.cfg
        w = env.world
        target = w.scene.objects[0]
        priors = load_priors(target.key, cfg.n_prior_samples)
        ranked = self._ranked_candidates(env)
        if not ranked:
            raise PlanningError(
                f"no grasp prior of {target.key!r} fits scene {w.scene.seed} (layer {target.layer})"
            )
        ik = ArmIK(w.scene.shelf_variant, env.cfg)
        front_x = env.cfg.shelf_front_x
        tried = 0
        # Spread the IK attempts over sides/modes instead of near-duplicate top candidates.
        seen: set[tuple[float, int]] = set()
        order = [
            r
            for r in ranked
            if (priors.side[r[0]], priors.mode[r[0]]) not in seen
            and not seen.add((priors.side[r[0]], priors.mode[r[0]]))
        ]
        order += [r for r in ranked if r not in order]
        for i, site, _q in order:
            if tried >= cfg.max_ik_candidates:
                break
            tried += 1
            rot = site[:3, :3]
            final = site[:3, 3]
            pre = final - rot[:, 0] * cfg.pre_grasp_offset
            fingers = rot[:, 2]
            # Slide back along the fingers until the fingertips are out of the shelf.
            out_dist = max(0.0, (pre[0] + 0.12 - (front_x - 0.03)) / max(fingers[0], 0.3))
            start = pre - fingers * out_dist
            n = max(2, int(np.ceil(out_dist / cfg.entry_step_m)))
            entry = np.linspace(start, pre, n + 1)
            for elbow in (-1.0, 1.0) if final[1] <= 0.1 else (1.0, -1.0):
                q_ready = ready_pose(ik, start, rot, elbow)
                q_ready[N_ARM:] = priors.preshape[i]
                if ik.shelf_distance_at(q_ready) < 0.005:
                    continue
                path, ok = solve_path(ik, q_ready, entry, rot)
                if not ok:
                    continue
                last, ok2 = solve_path(ik, path[-1], np.linspace(pre, final, 3)[1:], rot)
                if not ok2:
                    continue
                lift_pts = final + np.outer(
                    np.linspace(0, 1, cfg.lift_steps + 1)[1:], [0, 0, self._lift_height(env)]
                )
                lift, _ = solve_path(ik, last[-1], lift_pts, rot, iterations=30)
                reach = self._transit(ik, home_qpos(), q_ready, priors.preshape[i])
                for q in [*path, *last]:
                    q = q.copy()
                    q[N_ARM:] = priors.preshape[i]
                    reach.extend([q] * cfg.steps_per_waypoint)
                return _Plan(
                    reach=reach,
                    lift=lift,
                    preshape=priors.preshape[i].copy(),
                    closed=np.asarray(hand_lib.GRASP_MODES[MODE_NAMES[priors.mode[i]]].closed),
                    mode=MODE_NAMES[priors.mode[i]],
                    candidate=i,
                )
        raise PlanningError(
            f"none of {tried} grasp candidates of {target.key!r} has a collision-free arm path "
            f"in scene {w.scene.seed} (layer {target.layer}, shelf {w.scene.shelf_variant})"
        )

    def _lift_height(self, env) -> float:
        w = env.world
        t = w.scene.objects[0]
        lay = w.shelf.layer(t.layer)
        top = t.position[2] + t.extents[2] / 2
        return float(min(self.cfg.lift_m, lay.ceiling_bottom_z - top - 0.015))

    def _transit(
        self, ik: ArmIK, q0: np.ndarray, q1: np.ndarray, hand: np.ndarray
    ) -> list[np.ndarray]:
        """Smooth joint-space move home -> ready; the hand pre-shapes on the way."""
        n = self.cfg.transit_steps
        out = []
        for s in np.linspace(0, 1, n + 1)[1:]:
            u = 0.5 - 0.5 * np.cos(np.pi * s)
            q = (1 - u) * q0 + u * q1
            q[N_ARM:] = (1 - u) * q0[N_ARM:] + u * hand
            out.append(q)
        return out

    # -- acting ------------------------------------------------------------------------------

    def _threshold(self) -> tuple[float, float]:
        cat = self._env.world.scene.objects[0].category
        if cat == "deformable":
            return self.cfg.deformable_threshold_n, self.cfg.deformable_squeeze_rad
        return self.cfg.contact_threshold_n, self.cfg.squeeze_rad

    def _step(self, obs) -> np.ndarray:
        """Advance the state machine by one control step and return the action."""
        p = self.plan
        if p is None:
            raise InputError("ScriptedExpert.act called before reset(env)")
        if self.phase == "reach":
            a = p.reach[min(self.t, len(p.reach) - 1)].copy()
            self.t += 1
            if self.t >= len(p.reach):
                self.phase, self.t = "close", 0
                self.arm = a[:N_ARM].copy()
            return a
        if self.phase == "close":
            thr, squeeze = self._threshold()
            tac = np.asarray(obs["tactile"], float)
            delta = (p.closed - p.preshape) / self.cfg.close_steps
            for f, sl in enumerate(hand_lib.FINGER_SLICES):
                if not self.stopped[f] and tac[f] >= thr:
                    self.stopped[f] = True
                    # Position control: a target past the contact shape is the grip force.
                    q_now = np.asarray(obs["proprio"], float)[N_ARM:][sl]
                    self.hand_target[sl] = q_now + squeeze * np.sign(delta[sl] + 1e-9)
                if not self.stopped[f]:
                    self.hand_target[sl] = np.minimum(
                        self.hand_target[sl] + delta[sl], p.closed[sl] + 0.3
                    )
            self.close_t += 1
            enough = self.stopped[0] and self.stopped[1:].sum() >= 2
            if enough or self.stopped.all() or self.close_t >= self.cfg.max_close_steps:
                self.phase, self.t = "settle", 0
            return np.concatenate([self.arm, self.hand_target])
        if self.phase == "settle":
            self.t += 1
            if self.t >= 4:
                self.phase, self.t = "lift", 0
            return np.concatenate([self.arm, self.hand_target])
        if self.phase == "lift":
            q = p.lift[min(self.t, len(p.lift) - 1)]
            self.t += 1
            if self.t >= len(p.lift) + self.cfg.hold_steps:
                self.phase = "done"
            return np.concatenate([q[:N_ARM], self.hand_target])
        q = p.lift[-1]
        return np.concatenate([q[:N_ARM], self.hand_target])

    def act(self, obs) -> np.ndarray:
        return self._step(obs).astype(np.float32)

    def predict_chunk(self, obs) -> np.ndarray:
        """The next CHUNK actions from ``obs`` if nothing new is felt (no state change here)."""
        shadow = copy.copy(self)
        shadow.hand_target = self.hand_target.copy()
        shadow.stopped = self.stopped.copy()
        if hasattr(self, "arm"):
            shadow.arm = self.arm.copy()
        return np.stack([shadow._step(obs) for _ in range(CHUNK)]).astype(np.float32)


def _clear_of_scene_partial(env, points: np.ndarray) -> bool:
    """Entry sweep check: points outside the shelf are free; inside, the same test."""
    w = env.world
    inside = points[points[:, 0] > w.shelf.layer(1).interior.x_min - 0.02]
    return len(inside) == 0 or _clear_of_scene(env, inside, 0.003)
