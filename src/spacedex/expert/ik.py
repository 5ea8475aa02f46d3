"""Arm inverse kinematics for the hand's grasp site, with mink (differential IK on MuJoCo).

The IK runs on a kinematic copy of the robot and a shelf (no free objects), so the solver never
moves scene objects and can keep the arm clear of the boards. The shelf is a variant name (the
scene's exact model, the simulator's truth), a ``ShelfVariant``, or a ``ShelfDescription`` a
user measured (``sim.shelf.load_shelf_description``; ``"nominal"`` ships).
"""

from __future__ import annotations

import dataclasses
import functools

import mink
import mujoco
import numpy as np

from spacedex.sim.config import SimConfig
from spacedex.sim.robot import N_ARM, RobotIndex, add_robot
from spacedex.sim.shelf import ShelfDescription, ShelfVariant, add_shelf, as_variant

Shelf = str | ShelfVariant | ShelfDescription  # what ArmIK and ShelfGuard take


@dataclasses.dataclass(frozen=True)
class IKResult:
    q: np.ndarray  # (22,) joint positions (hand joints copied from the seed)
    position_error: float  # m
    rotation_error: float  # rad
    min_shelf_distance: float  # m, smallest robot–shelf signed distance (negative: penetrating)

    @property
    def ok(self) -> bool:
        return self.position_error < 5e-3 and self.rotation_error < 0.05


@functools.lru_cache(maxsize=8)
def _ik_model(
    variant: ShelfVariant | None, shelf_front_x: float, base: tuple[float, float, float]
) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_robot(spec, base)
    if variant is not None:
        add_shelf(spec, variant, shelf_front_x)
    return spec.compile()


def shelf_model(shelf: Shelf | None, cfg: SimConfig) -> tuple[ShelfVariant | None, float]:
    """(variant, x of its open front) for a shelf argument: a description brings its own front
    edge, a variant or name stands at ``cfg.shelf_front_x``."""
    if shelf is None:
        return None, cfg.shelf_front_x
    if isinstance(shelf, ShelfDescription):
        return shelf.variant(), shelf.front_x
    return as_variant(shelf), cfg.shelf_front_x


class ArmIK:
    """Solves for arm joints that put ``grasp_site`` at a pose; the hand joints are left as given."""

    def __init__(
        self,
        shelf_variant: Shelf | None = None,
        cfg: SimConfig | None = None,
        *,
        posture_cost: float = 1e-2,
        shelf_clearance: float = 0.01,
        first_guarded_link: str = "arm_link3",
    ) -> None:
        """``shelf_variant``: a variant name, a ShelfVariant, a ShelfDescription, or None (no
        shelf: forward kinematics and free IK)."""
        cfg = cfg or SimConfig()
        variant, self.front_x = shelf_model(shelf_variant, cfg)
        self.model = _ik_model(variant, self.front_x, tuple(cfg.robot_base))
        self.robot = RobotIndex.from_model(self.model)
        self.configuration = mink.Configuration(self.model)
        self.task = mink.FrameTask("grasp_site", "site", position_cost=1.0, orientation_cost=0.3)
        self.posture = mink.PostureTask(self.model, cost=posture_cost)
        self.limits: list = [mink.ConfigurationLimit(self.model)]
        shelf_geoms = [
            self.model.geom(g).name
            for g in range(self.model.ngeom)
            if self.model.geom(g).name.startswith("shelf/")
        ]
        if shelf_geoms:
            hand_and_forearm = [
                self.model.geom(g).name
                for g in self.robot.geoms
                if self.model.geom(g).name
                and self.model.geom_bodyid[g] >= self.model.body(first_guarded_link).id
            ]
            self.limits.append(
                mink.CollisionAvoidanceLimit(
                    self.model,
                    [(hand_and_forearm, shelf_geoms)],
                    minimum_distance_from_collisions=shelf_clearance,
                    collision_detection_distance=shelf_clearance + 0.05,
                )
            )
        self._shelf_geoms = np.array([self.model.geom(n).id for n in shelf_geoms], dtype=int)

    def solve(
        self,
        q_seed: np.ndarray,
        position: np.ndarray,
        rotation: np.ndarray,
        *,
        iterations: int = 150,
        dt: float = 0.05,
        posture: np.ndarray | None = None,
    ) -> IKResult:
        """``posture``: joints the null space is pulled toward (default: stay near the seed)."""
        q = np.zeros(self.model.nq)
        q[self.robot.qpos] = q_seed
        self.configuration.update(q)
        pull = q.copy()
        if posture is not None:
            if np.shape(posture) != np.shape(q_seed):
                raise ValueError(
                    f"posture has shape {np.shape(posture)}; expected the seed's, {np.shape(q_seed)}"
                )
            pull[self.robot.qpos] = posture
        self.posture.set_target(pull)
        target = mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(np.asarray(rotation)), np.asarray(position)
        )
        self.task.set_target(target)
        tasks = [self.task, self.posture]
        for _ in range(iterations):
            try:
                v = mink.solve_ik(self.configuration, tasks, dt, "daqp", 1e-3, limits=self.limits)
            except mink.exceptions.NoSolutionFound:
                break  # boxed in (already inside the shelf clearance): keep what was reached
            v[self.robot.qvel[N_ARM:]] = 0.0  # the hand keeps its shape during reaching
            self.configuration.integrate_inplace(v, dt)
            err = self.task.compute_error(self.configuration)
            if np.linalg.norm(err[:3]) < 1e-4 and np.linalg.norm(err[3:]) < 1e-3:
                break
        err = self.task.compute_error(self.configuration)
        q_out = np.asarray(q_seed, dtype=float).copy()
        q_out[:N_ARM] = self.configuration.q[self.robot.qpos[:N_ARM]]
        return IKResult(
            q=q_out,
            position_error=float(np.linalg.norm(err[:3])),
            rotation_error=float(np.linalg.norm(err[3:])),
            min_shelf_distance=self._shelf_distance(),
        )

    def site_poses(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grasp-site positions (..., 3) and rotations (..., 3, 3) of joints (..., 22), by
        forward kinematics on this kinematic model (its scratch data; ``solve`` resets it)."""
        joints = np.asarray(joints, np.float64)
        rows = joints.reshape(-1, joints.shape[-1])
        pos, rot = np.empty((len(rows), 3)), np.empty((len(rows), 3, 3))
        d, site, n = self.configuration.data, self.robot.grasp_site, len(self.robot.qpos)
        for t, q in enumerate(rows):
            d.qpos[self.robot.qpos] = q[:n]
            mujoco.mj_kinematics(self.model, d)
            pos[t], rot[t] = d.site_xpos[site], d.site_xmat[site].reshape(3, 3)
        lead = joints.shape[:-1]
        return pos.reshape(*lead, 3), rot.reshape(*lead, 3, 3)

    def shelf_distance_at(self, q: np.ndarray) -> float:
        """Smallest robot-shelf signed distance at joint positions ``q`` (22,)."""
        qq = np.zeros(self.model.nq)
        qq[self.robot.qpos] = q
        self.configuration.update(qq)
        return self._shelf_distance()

    def _shelf_distance(self) -> float:
        if self._shelf_geoms.size == 0:
            return float("inf")
        d = self.configuration.data
        mujoco.mj_forward(self.model, d)
        best = float("inf")
        fromto = np.zeros(6)
        for g in self.robot.geoms:
            for s in self._shelf_geoms:
                dist = mujoco.mj_geomDistance(self.model, d, int(g), int(s), 0.05, fromto)
                best = min(best, dist)
        return best


def ready_pose(
    ik: ArmIK, position: np.ndarray, rotation: np.ndarray, elbow_side: float | None = None
) -> np.ndarray:
    """A collision-free seed in front of the shelf at the target's height, with the hand already
    turned to ``rotation`` and the elbow out to one side at about the hand's height: from there
    the forearm enters the shelf level, under the ceiling board, and IK into the shelf converges.
    """
    from spacedex.sim.robot import home_qpos

    position = np.asarray(position, float)
    if elbow_side is None:
        elbow_side = -1.0 if position[1] <= 0.1 else 1.0
    front = np.array([ik.front_x - 0.12, position[1], position[2]])
    # A point 5 cm above the wrist line, off to the side and out of the shelf.
    elbow = np.array([ik.front_x - 0.10, position[1] + elbow_side * 0.16, position[2] + 0.08])
    free = _free_ik()
    q = np.zeros(free.model.nq)
    q[free.robot.qpos] = home_qpos()
    free.configuration.update(q)
    free.posture.set_target(q)
    free.task.set_target(
        mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(np.asarray(rotation)), front)
    )
    elbow_task = mink.FrameTask("arm_link4", "body", position_cost=0.3, orientation_cost=0.0)
    elbow_task.set_target(mink.SE3.from_translation(elbow))
    for _ in range(250):
        v = mink.solve_ik(
            free.configuration,
            [free.task, elbow_task, free.posture],
            0.05,
            "daqp",
            1e-3,
            limits=free.limits,
        )
        v[free.robot.qvel[N_ARM:]] = 0.0
        free.configuration.integrate_inplace(v, 0.05)
    out = home_qpos()
    out[:N_ARM] = free.configuration.q[free.robot.qpos[:N_ARM]]
    return out


@functools.lru_cache(maxsize=1)
def _free_ik() -> ArmIK:
    return ArmIK(None)


def solve_path(
    ik: ArmIK,
    q_start: np.ndarray,
    positions: np.ndarray,
    rotation: np.ndarray,
    *,
    iterations: int = 40,
    posture: np.ndarray | None = None,
) -> tuple[list[np.ndarray], bool]:
    """IK along a sequence of nearby positions (each solve seeded by the last): a Cartesian path
    that the collision limit keeps clear of the shelf. ``rotation`` is one (3, 3) orientation
    for every point or one per point (N, 3, 3). Returns the joint waypoints and whether every
    point was reached. ``posture`` as in ``ArmIK.solve``."""
    rotation = np.asarray(rotation, float)
    if rotation.shape not in ((3, 3), (len(positions), 3, 3)):
        raise ValueError(
            f"rotation has shape {rotation.shape}; expected (3, 3) or one per point, "
            f"({len(positions)}, 3, 3)"
        )
    rotations = np.broadcast_to(rotation, (len(positions), 3, 3))
    q = np.asarray(q_start, float)
    out, ok = [], True
    for p, rot in zip(positions, rotations, strict=True):
        res = ik.solve(q, np.asarray(p), rot, iterations=iterations, posture=posture)
        ok &= res.position_error < 8e-3 and res.rotation_error < 0.08
        q = res.q
        out.append(q)
    final = ik.solve(q, np.asarray(positions[-1]), rotations[-1], iterations=150, posture=posture)
    out[-1] = final.q
    return out, bool(ok and final.ok and final.min_shelf_distance > -0.003)


class ShelfGuard:
    """Keeps commanded arm poses clear of a known shelf, for any controller: a variant name
    (the scene's exact model), a ShelfVariant or a ShelfDescription (what a user measured).

    ``filter(q, q_now)`` returns the arm joints nearest ``q`` that the collision limit allows,
    reached from the measured joints ``q_now`` (or, without them, from the last command it
    returned): mink steps of a joint-space posture task under the same hand-and-forearm /
    shelf ``CollisionAvoidanceLimit`` the expert's IK uses. Where the request stays clear of the
    shelf it comes back unchanged (at 6 mm it changed 13 of the expert's 1,139 arm commands, by
    at most 0.006 rad); a request into a board stops short of it and keeps its sideways part,
    so the hand slides along instead of striking. With ``max_step`` (rad), no arm joint moves
    further than that from the last command per call: a jump between chunks swings the arm off
    the straight joint-space way the limit checked. With ``brake`` (control steps) and the
    measured joints, the clearance grows by that many steps of the arm's measured approach to
    the shelf: a position-servoed arm lags its commands by up to 0.12 rad at speed and carries
    on for a few mm after a command stops. The hand joints are never changed.
    """

    def __init__(
        self,
        shelf_variant: Shelf,
        cfg: SimConfig | None = None,
        *,
        clearance: float = 0.002,
        iterations: int = 4,
        max_step: float | None = None,
        substep: float = 0.025,
        brake: float = 0.0,
    ) -> None:
        self._ik = ArmIK(shelf_variant, cfg, shelf_clearance=clearance)
        self._posture = mink.PostureTask(self._ik.model, cost=1.0)
        # Held as an equality constraint: zeroing the hand's velocity after the solve instead
        # let the QP meet the collision limit by moving a finger, then the arm went in anyway.
        self._hand_fixed = mink.DofFreezingTask(
            self._ik.model, dof_indices=[int(i) for i in self._ik.robot.qvel[N_ARM:]]
        )
        self.iterations = iterations
        self.max_step = max_step
        jnt = self._ik.model.dof_jntid[self._ik.robot.qvel]
        # Each mink step moves an arm joint at most ``substep`` rad and the limit is linearised
        # afresh: in one 0.09 rad step the fingertips, 4 mm under a board, swung up into it
        # although the limit, linearised where they started, saw them moving away (trial 3).
        self.substep = substep
        arm = {self._ik.model.joint(int(j)).name: substep for j in jnt[:N_ARM]}
        self._limits = [*self._ik.limits, mink.VelocityLimit(self._ik.model, arm)]
        # A command beyond a joint's range makes the frozen-hand QP infeasible: clip first,
        # as the robot's own position limits would.
        self._low, self._high = self._ik.model.jnt_range[jnt].T
        self.clearance, self.brake = clearance, brake
        self._collision = next(
            (lim for lim in self._ik.limits if isinstance(lim, mink.CollisionAvoidanceLimit)),
            None,
        )
        self._last: np.ndarray | None = None
        self._distance: float | None = None  # measured robot-shelf distance at the last call

    def reset(self, q: np.ndarray) -> None:
        """Start from ``q`` (22,), the robot's joints now."""
        self._last = np.asarray(q, float).copy()
        self._distance = None

    def filter(self, q_cmd: np.ndarray, q_now: np.ndarray | None = None) -> np.ndarray:
        if self._last is None:
            raise RuntimeError("ShelfGuard.reset(q) before filter()")
        ik = self._ik
        q_cmd = np.clip(np.asarray(q_cmd, float), self._low, self._high)
        if self.max_step is not None:
            step = np.clip(q_cmd[:N_ARM] - self._last[:N_ARM], -self.max_step, self.max_step)
            q_cmd[:N_ARM] = self._last[:N_ARM] + step
        q = np.zeros(ik.model.nq)
        # From where the arm is: it lags its commands, and the way from there to a command
        # that is itself clear may still cut a board (unseen trial 0).
        start = q_now if q_now is not None else self._last
        if self.brake and q_now is not None and self._collision is not None:
            distance = ik.shelf_distance_at(np.asarray(q_now, float))
            approach = 0.0 if self._distance is None else max(0.0, self._distance - distance)
            self._distance = distance
            margin = self.clearance + self.brake * approach
            self._collision.minimum_distance_from_collisions = margin
            self._collision.collision_detection_distance = margin + 0.05
        q[ik.robot.qpos] = np.clip(start, self._low, self._high)
        q[ik.robot.qpos[N_ARM:]] = q_cmd[N_ARM:]
        ik.configuration.update(q)
        target = q.copy()
        target[ik.robot.qpos] = q_cmd
        self._posture.set_target(target)
        gap = float(np.abs(q_cmd[:N_ARM] - q[ik.robot.qpos[:N_ARM]]).max())
        for _ in range(max(self.iterations, int(np.ceil(gap / self.substep)) + 1)):
            try:
                v = mink.solve_ik(
                    ik.configuration,
                    [self._posture],
                    1.0,  # dt: mink's collision bound is gain * gap / dt on dq, so 1 step
                    "daqp",
                    1e-3,
                    limits=self._limits,
                    constraints=[self._hand_fixed],
                )
            except mink.exceptions.NoSolutionFound:
                break  # boxed in by the limits: keep what the steps so far reached
            ik.configuration.integrate_inplace(v, 1.0)
        out = q_cmd.copy()
        out[:N_ARM] = ik.configuration.q[ik.robot.qpos[:N_ARM]]
        self._last = out
        return out
