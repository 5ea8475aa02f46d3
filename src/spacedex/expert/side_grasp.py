"""The scripted expert: a side grasp driven by online differential IK, step by step like a
teleoperator.

Each control step moves a Cartesian target for ``grasp_site`` at a capped speed and runs a few
mink iterations of ``ArmIK`` from the previous command (rate-limited per joint), so the arm never
jumps between IK branches and the shelf-collision limit acts on every step. Phases: a
joint-space glide out of home onto one IK branch (``_glide``), down to a point well in front of
the target's layer, on to the shelf front, into the shelf beside the target, onto its side,
per-finger closing until tactile contact or a stalled joint, lift, hold. Two families
(``sim.scene.grasp_side``): thumb up from the target's -y side, or thumb down from its +y side
for fruit and short targets.

Measured success and its failure causes: docs/expert.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Generator

import numpy as np

from spacedex.config import Config, check, check_range
from spacedex.expert.ik import ArmIK
from spacedex.sim.robot import FINGERS, JOINTS, N_ARM, WRIST_TO_SITE, home_qpos
from spacedex.sim.scene import grasp_side
from spacedex.sim.shelf import LIP_THICKNESS, get_variant

# Hand axes in the world (columns: palm normal, thumb side, fingers), fingers into the shelf.
SIDE_ROTATION = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # palm +y
LOW_ROTATION = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # palm -y
PALM_FACE_TO_SITE = 0.031  # m: grasp_site is 4.5 cm from the palm's mid-plane, 3.1 from its face
FINGERTIP_REACH = 0.1  # m: straight fingertips beyond grasp_site
FINGERTIP_DROP = 0.046  # m: lowest fingertip surface below grasp_site, hand level (+6 mm gap)
PALM_BEHIND_SITE = 0.085  # m: the palm's wrist end lies this far behind grasp_site
WRIST_HALF = 0.068  # m: farthest reach of the j6 housing (r 0.046, half-length 0.05) from its axis
# m: the hand's highest point above grasp_site while it enters (5-10 cm measured over six train
# seeds of both families, AABBs of the wrist and hand geoms): bounds ``entry_rise`` under the ceiling.
HAND_ABOVE_SITE = 0.10
TIPPED_DEG = 30.0  # degrees: a target tilted further is planned as it lies (lying_half_extents)
_FINGER_JOINTS = {f: [JOINTS.index(j) for j in JOINTS[N_ARM:] if j.startswith(f) and not j.endswith("rot")] for f in FINGERS}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class SideGraspConfig(Config):
    min_height: float = 0.056  # m above the board: keeps the upright palm's lower edge clear
    # m between palm face and the target's side before closing; negative: the palm is driven
    # 8 mm into the side and presses it against the closing fingers. With +6 mm the curling
    # fingers dragged large cubes off towards the robot, and the hand, further out, met walls
    # and the divider (120-seed probe: 105/120 with +0.006, 112/120 with -0.008).
    palm_gap: float = -0.008
    along: float = -0.015  # m: target centre this far behind grasp_site along the fingers
    # ``along`` for a blocker's grasp (None: the same). The scene leaves 0.8-3 cm between a
    # blocker and the target behind it, and the fingertips, 10 cm past grasp_site, pushed that
    # target in 20 of 49 blocked trials at -0.015; at 0.01 for every grasp, in 12 of 52.
    blocker_along: float | None = None
    # ``palm_gap`` for a blocker's grasp (None: the same). Driven 8 mm into a blocker's side,
    # the palm shoved it 2 cm across into the target beside it, which slid or toppled.
    blocker_palm_gap: float | None = None
    lateral: float = 0.04  # m: enter this far off the target's side, then close in
    # Thumb-down family (targets too short for the thumb-up palm, ``scene.grasp_side``).
    low_min_height: float = 0.05  # m: the palm's lower edge, now on the thumb side, stays clear
    low_thumb_drop: float = 0.012  # m: the thumb sits this far below grasp_site
    low_thumb_rot: float = 0.3  # rad: the open thumb swung towards the board, behind the target
    low_board_height: float = 0.048  # m: once the palm is past the lip, down to board + this
    # Deep grasps: the wrist's pitch housing (WRIST_HALF) must ride over the board and a front
    # lip, so the grasp goes higher on a tall target, then the fingers tilt down up to max_pitch.
    top_margin: float = 0.035  # m: grasp_site at least this far under a tall target's top
    wrist_clearance: float = (
        0.02  # m kept between the wrist housing and the board or lip (tracking lag)
    )
    max_pitch: float = 0.35  # rad
    out_x: float = 0.12  # m in front of the shelf for the first waypoint
    # m: cross the shelf's front this much higher than the grasp, then descend once the palm is
    # past the lip (0: level all the way in). At the grasp height the fingertips pass the lip
    # by about 1 cm; a cloned controller that arrives a few cm low strikes it. Capped so the
    # hand's top stays ``wrist_clearance`` / 2 under the ceiling board.
    entry_rise: float = 0.0
    # Transit first to a point this far before that one: descending straight to it, the lagging
    # hand's fingertips cut the front edge of the board above (layer 1, seeds 1, 7, 10 of fruit).
    pre_back: float = 0.08
    transit_speed: float = 0.35  # m/s
    entry_speed: float = 0.15
    lift_m: float = 0.06
    lift_speed: float = 0.08
    ik_iterations: int = 6
    max_joint_speed: float = 2.0  # rad/s per arm joint
    contact_n: float = 0.6  # reduced tactile per finger that counts as contact
    deformable_contact_n: float = 0.3
    squeeze_rad: float = 0.3  # extra flexion commanded past contact
    deformable_squeeze_rad: float = 0.05  # soft shells yield: a light, slow, early-stopped close
    close_rate: float = 0.1  # rad per control step
    stall_rad: float = 0.15  # a joint this far behind its command is blocked
    deformable_close_rate: float = 0.06
    deformable_stall_rad: float = 0.08
    close_steps: int = 40
    hold_steps: int = 30
    # An arm pose that reaches into layer 2 well: seeds the search for a reachable first waypoint.
    nominal_arm: tuple[float, ...] = (-0.7, 0.97, 0.51, 2.31, -0.36, -1.48, 1.15)
    # Leave home by a smooth joint-space glide to an IK solution at the first waypoint, solved
    # from ``nominal_arm``: every demo then takes the same IK branch, a function of where the
    # target is. Tracked step by step from home, the branch depended on the first few solves
    # (joint std over demos up to 2.3 rad at closure), which a learned policy cannot predict.
    joint_transit: bool = True
    glide_clearance: float = 0.01  # m: the glide's poses keep this far from the shelf
    # m behind the first waypoint, tried in turn. Further back (12, 18 cm) the glide ended on an
    # elbow branch that then hit the shelf entering layer 1 (probe seeds 13, 28, 31).
    glide_back: tuple[float, ...] = (0.0, 0.06)
    # m: glide to the nearest pose when the point is at most this far out of reach (transit then
    # carries on as near as the arm gets). Requiring 1 cm sent a third of the probe's seeds
    # down the Cartesian transit; gliding to a pose 14 cm off hit the shelf (seed 12).
    glide_reach: float = 0.07

    def validate(self) -> None:
        check_range("glide_clearance", self.glide_clearance, 0.0)
        check_range("glide_reach", self.glide_reach, 0.0)
        check_range("entry_rise", self.entry_rise, 0.0, 0.1)
        check(
            len(self.glide_back) > 0 and all(b >= 0 for b in self.glide_back),
            f"glide_back={self.glide_back!r}: expected one or more distances >= 0 (m)",
        )


@dataclasses.dataclass(frozen=True)
class GraspPlan:
    """Where the hand goes, in order, for one grasp family."""

    family: str  # "side" (thumb up, on the target's -y side) or "low" (thumb down, +y side)
    rotation: np.ndarray  # hand axes in the world (palm normal, thumb side, fingers)
    waypoints: tuple[tuple[str, np.ndarray], ...]  # (phase, grasp_site position); last = grasp
    hand: np.ndarray  # (15,) pre-shape while entering
    lift: float  # m the grasp rises: less than ``lift_m`` where the wrist is under the ceiling


class SideGrasp:
    """``reset(env)`` then ``act(obs) -> (22,)`` joint targets each control step."""

    def __init__(self, cfg: SideGraspConfig | None = None) -> None:
        self.cfg = cfg or SideGraspConfig()
        self._script: Generator[np.ndarray, dict, None] | None = None
        self._last: np.ndarray | None = None
        self.phase = "idle"
        self.family: str | None = None
        self.transit: str | None = None  # "glide" (joint space) or "cartesian", once planned

    def reset(self, env) -> None:
        self._script = self._run(env.unwrapped)
        self._last = None
        next(self._script)  # prime: the first send() receives an observation

    def act(self, obs: dict) -> np.ndarray:
        """The next joint targets; once the script has finished, it keeps holding the last."""
        if self._script is None and self._last is None:
            raise RuntimeError("call reset(env) before act(obs)")
        if self._script is not None:
            try:
                self._last = self._script.send(obs)
            except StopIteration:
                self._script = None
                self.phase = "done"
        return self._last

    def predict_chunk(self, obs: dict, horizon: int = 32) -> np.ndarray:
        """A reactive script has no open-loop future: its current command held for ``horizon``
        steps, without advancing it. Run it with ``act`` (the agent does)."""
        held = self._last if self._last is not None else np.asarray(obs["proprio"], np.float32)
        return np.tile(held, (horizon, 1))

    # -- the script ---------------------------------------------------------------------------
    def plan(self, env) -> GraspPlan:
        """The grasp family and waypoints for the current goal, from its pose right now."""
        cfg, w, d = self.cfg, env.world, env.data
        goal = w.scene.objects[env.goal_index]
        body = w.object_body_ids[env.goal_index]
        centre = d.xipos[body].copy()
        board = w.shelf.layer(goal.layer).board_top_z
        floor = board + get_variant(w.scene.shelf_variant).lip_height  # what the hand passes over
        # A target toppled by the removals is planned as it lies; upright, as it was drawn.
        lying = lying_half_extents(goal, d.xmat[body].reshape(3, 3))
        if lying is None:
            half_y, height = half_extents(goal.category, goal.extents, goal.yaw)[1], goal.extents[2]
            top = board + height
        else:
            half_y, height = lying[1], 2 * lying[2]
            top = centre[2] + lying[2]
        hand = home_qpos()[N_ARM:].copy()
        hand[0] = 0.0  # thumb_rot: thumb straight out of the palm
        side = grasp_side(goal.category, height)
        if side > 0:  # thumb down: the thumb and the index finger reach low on the target
            z = max(floor + cfg.low_min_height, centre[2] + cfg.low_thumb_drop)
            highest = centre[2] + cfg.low_thumb_drop + 0.01
            family, rotation = "low", LOW_ROTATION
            # Swung towards the board, the thumb stands behind the target's lower half; straight
            # out, it pressed a small fruit's upper half and the fruit slipped out under it.
            hand[0] = cfg.low_thumb_rot
        else:
            z = max(centre[2], floor + cfg.min_height)
            highest = top - cfg.top_margin
            family, rotation = "side", SIDE_ROTATION
        blocker = env.goal_index != 0  # scene object 0 is the target
        along = cfg.blocker_along if blocker and cfg.blocker_along is not None else cfg.along
        gap = cfg.blocker_palm_gap if blocker and cfg.blocker_palm_gap is not None else cfg.palm_gap
        x = centre[0] - along
        y = centre[1] + side * (half_y + gap - PALM_FACE_TO_SITE)
        pitch, z = self._wrist_pitch(env, x, z, max(z, highest), floor)
        grasp = np.array([x, y, z])
        if pitch:
            c, s = np.cos(pitch), np.sin(pitch)
            rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]) @ rotation
        beside = grasp + np.array([0.0, side * cfg.lateral, 0.0])
        ceiling = w.shelf.layer(goal.layer).ceiling_bottom_z
        room = ceiling - cfg.wrist_clearance / 2 - HAND_ABOVE_SITE - beside[2]
        rise = float(np.clip(room, 0.0, cfg.entry_rise))
        # Past ``cross_x`` the palm's wrist end is over the board, behind the lip.
        cross_x = env.cfg.shelf_front_x + LIP_THICKNESS + 0.01 + PALM_BEHIND_SITE
        cross = np.array([min(cross_x, beside[0]), beside[1], beside[2] + rise])
        out = self._reachable_front_point(env, cross, rotation)
        # Once the whole palm is past the lip, the thumb-down hand may go lower, to the board:
        # its lower edge only had to clear the lip on the way in.
        past_lip = x > cross_x
        if family == "low" and past_lip:
            lowest = max(board + cfg.low_board_height, centre[2] + cfg.low_thumb_drop)
            wrist = self._wrist_height(env, x)
            if wrist is not None:  # the tilted wrist housing still rides over the floor
                lowest = max(lowest, floor + wrist - WRIST_TO_SITE * np.sin(pitch))
            grasp = grasp.copy()
            grasp[2] = min(grasp[2], lowest)
        # Come down well before the shelf, as near as the arm gets (``follow(closest=True)``):
        # descending straight onto ``out``, the fingertips lead and sweep the front edges.
        before = out - np.array([cfg.pre_back, 0.0, 0.0])
        entry = (("enter", cross),) if rise > 0 else ()
        waypoints = (
            ("transit", before), ("transit", out), *entry, ("enter", beside), ("approach", grasp)
        )  # fmt: skip
        return GraspPlan(
            family, rotation, waypoints, hand, self._lift(env, goal.layer, grasp, pitch)
        )

    def _run(self, env) -> Generator[np.ndarray, dict, None]:
        cfg, w, d = self.cfg, env.world, env.data
        goal = w.scene.objects[env.goal_index]
        plan = self.plan(env)
        self.family = plan.family
        grasp, hand, rotation = plan.waypoints[-1][1], plan.hand, plan.rotation
        ik = ArmIK(w.scene.shelf_variant, env.cfg)
        obs = yield np.zeros(len(JOINTS), np.float32)
        q = np.asarray(obs["proprio"], dtype=float).copy()
        target = d.site_xpos[w.robot.grasp_site].copy()

        max_step = cfg.max_joint_speed / env.cfg.control_hz

        def follow(goal_pos, speed, steps, tol, hand_cmd, *, closest=False):
            """Track ``goal_pos``; with ``closest``, stop once the hand stops getting nearer
            (a point the arm cannot reach with this hand orientation)."""
            nonlocal q, target, obs
            last = None
            for _ in range(steps):
                step = speed / env.cfg.control_hz
                delta = goal_pos - target
                dist = np.linalg.norm(delta)
                target = goal_pos.copy() if dist <= step else target + delta / dist * step
                q_ik = ik.solve(q, target, rotation, iterations=cfg.ik_iterations).q
                # Rate-limit the arm: the first solves turn the hand from its home orientation
                # to the grasp's, which would otherwise be a jump of up to 2.5 rad in one step.
                q[:N_ARM] += np.clip(q_ik[:N_ARM] - q[:N_ARM], -max_step, max_step)
                q[N_ARM:] = hand_cmd
                obs = yield q.astype(np.float32)
                site = env.data.site_xpos[w.robot.grasp_site].copy()
                if dist <= step and np.linalg.norm(site - goal_pos) < tol:
                    return
                stalled = last is not None and np.linalg.norm(site - last) < 1e-3
                if closest and dist <= step and stalled:
                    return
                last = site

        limits = {"transit": (cfg.transit_speed, 120, 0.03), "enter": (cfg.entry_speed, 80, 0.012),
                  "approach": (cfg.entry_speed, 30, 0.012)}  # fmt: skip
        glide = (
            self._glide(env, ik, q, plan.waypoints[0][1], rotation) if cfg.joint_transit else None
        )
        self.transit = "cartesian" if glide is None else "glide"
        if glide is not None:
            self.phase = "glide"  # the hand comes down here: recovery's shelf_hit fires in it too
            path, target = glide  # go on from where the glide commanded the hand, not where it lags
            for q_cmd in path:
                q = q_cmd.copy()
                q[N_ARM:] = hand
                obs = yield q.astype(np.float32)
        for i, (self.phase, goal_pos) in enumerate(plan.waypoints):
            yield from follow(goal_pos, *limits[self.phase], hand, closest=i == 0)

        self.phase = "close"
        deformable = goal.category == "deformable"
        threshold = cfg.deformable_contact_n if deformable else cfg.contact_n
        squeeze = cfg.deformable_squeeze_rad if deformable else cfg.squeeze_rad
        rate = cfg.deformable_close_rate if deformable else cfg.close_rate
        stall = cfg.deformable_stall_rad if deformable else cfg.stall_rad
        high = env.action_space.high
        cmd = q.copy()
        done = dict.fromkeys(FINGERS, False)
        for _ in range(cfg.close_steps):
            now = np.asarray(obs["proprio"], dtype=float)
            for i, finger in enumerate(FINGERS):
                idx = _FINGER_JOINTS[finger]
                if done[finger]:
                    continue
                # Contact on the fingertip taxels, or a joint lagging its command (a phalanx the
                # taxels do not cover is pressing): hold a fixed squeeze past where it stands,
                # or a soft object keeps yielding and the finger never stops.
                if obs["tactile"][i] > threshold or any(cmd[j] - now[j] > stall for j in idx):
                    done[finger] = True
                    cmd[idx] = np.minimum(now[idx] + squeeze, high[idx])
                    continue
                moving = [j for j in idx if cmd[j] < high[j] - 1e-3]
                if not moving:  # every joint at its limit
                    done[finger] = True
                for j in moving:
                    cmd[j] = min(cmd[j] + rate, high[j])
            obs = yield cmd.astype(np.float32)
            if all(done.values()):
                break
        for _ in range(6):
            obs = yield cmd.astype(np.float32)

        self.phase = "lift"
        q = cmd.copy()
        yield from follow(
            grasp + np.array([0.0, 0.0, plan.lift]), cfg.lift_speed, 40, 0.01, cmd[N_ARM:]
        )
        self.phase = "hold"
        for _ in range(cfg.hold_steps):
            obs = yield q.astype(np.float32)

    def _glide(
        self, env, ik: ArmIK, q0: np.ndarray, position: np.ndarray, rotation: np.ndarray
    ) -> tuple[list[np.ndarray], np.ndarray] | None:
        """Joint commands, and the hand position they end at, from ``q0`` to an IK pose at
        ``position`` (or, where the way there sweeps the fingers through a board's front edge,
        at a point further back), on a minimum-jerk profile whose peak speed is
        ``max_joint_speed``. None when no such point is in reach or every way there comes within
        ``glide_clearance`` of the shelf: then the Cartesian transit runs alone."""
        seed = np.asarray(q0, float).copy()
        seed[:N_ARM] = self.cfg.nominal_arm
        free = ArmIK(None, env.cfg)
        max_step = self.cfg.max_joint_speed / env.cfg.control_hz
        for back in self.cfg.glide_back:
            point = position - np.array([back, 0.0, 0.0])
            solved = free.solve(seed, point, rotation, iterations=200)
            if solved.position_error > self.cfg.glide_reach:  # out of reach, this orientation
                continue
            goal = solved.q
            delta = goal[:N_ARM] - q0[:N_ARM]
            steps = max(2, int(np.ceil(1.875 * np.abs(delta).max() / max_step)))  # min-jerk peak
            path = []
            for t in np.linspace(0.0, 1.0, steps + 1)[1:]:
                q = np.asarray(q0, float).copy()
                q[:N_ARM] += delta * (10 * t**3 - 15 * t**4 + 6 * t**5)
                if ik.shelf_distance_at(q) < self.cfg.glide_clearance:
                    break
                path.append(q)
            else:
                return path, free.configuration.data.site_xpos[free.robot.grasp_site].copy()
        return None

    def _lift(self, env, layer: int, grasp: np.ndarray, pitch: float) -> float:
        """How far to lift: ``lift_m``, less where the wrist housing is inside the shelf and
        would reach the ceiling board (train seeds 67, 89, 93 hit it lifting a deep grasp), but
        never under the success lift."""
        if self._wrist_height(env, grasp[0]) is None:
            return self.cfg.lift_m
        top = grasp[2] + WRIST_TO_SITE * np.sin(pitch) + WRIST_HALF
        room = env.world.shelf.layer(layer).ceiling_bottom_z - top - self.cfg.wrist_clearance / 2
        return float(np.clip(room, env.cfg.success_lift_m + 0.005, self.cfg.lift_m))

    def _wrist_pitch(
        self, env, x: float, z: float, highest: float, floor: float
    ) -> tuple[float, float]:
        """Fingers-down tilt (rad) and grasp height for a deep grasp whose wrist ends over the
        board: the wrist housing must ride over the board (and lip). First grasp higher on the
        target (up to ``highest``), then tilt, keeping the tilted fingertips over the lip.
        No tilt when the wrist stays in front of the shelf."""
        wrist = self._wrist_height(env, x)
        if wrist is None:
            return 0.0, z
        z = min(max(z, floor + wrist), max(z, highest))
        sin_w = (floor + wrist - z) / WRIST_TO_SITE  # tilt the wrist needs at this height
        if sin_w <= 0:
            return 0.0, z
        sin_f = (z - floor - FINGERTIP_DROP) / FINGERTIP_REACH  # tilt the fingertips allow
        if sin_w > sin_f:  # both cannot hold here: the lowest height where both just do
            sin_w = (wrist - FINGERTIP_DROP) / (WRIST_TO_SITE + FINGERTIP_REACH)
            z = floor + FINGERTIP_DROP + FINGERTIP_REACH * sin_w
        pitch = min(float(np.arcsin(sin_w)), self.cfg.max_pitch)
        return pitch, max(z, floor + wrist - WRIST_TO_SITE * np.sin(pitch))

    def _wrist_height(self, env, x: float) -> float | None:
        """Height of the wrist axis above the floor that its housing needs, for a grasp at
        ``x``; None when the housing stays in front of the shelf. The housing is bounded by a
        circle of WRIST_HALF about the axis: while the axis is in front of the shelf, only the
        part of that circle past the front edge must clear the floor."""
        dx = max(0.0, env.cfg.shelf_front_x - (x - WRIST_TO_SITE))
        if dx >= WRIST_HALF:
            return None
        return float(np.sqrt(WRIST_HALF**2 - dx**2)) + self.cfg.wrist_clearance

    def _reachable_front_point(self, env, entry: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """The farthest point in front of the shelf, at ``entry``'s lane and height (the grasp
        height, or above it by ``entry_rise``), that the arm reaches with the hand level (none
        may exist near y = 0 on layers 2–3; then the nearest)."""
        free = ArmIK(None, env.cfg)
        seed = home_qpos()
        seed[:N_ARM] = self.cfg.nominal_arm
        for offset in np.arange(self.cfg.out_x, 0.035, -0.02):
            point = np.array([env.cfg.shelf_front_x - offset, entry[1], entry[2]])
            if free.solve(seed, point, rotation, iterations=200).position_error < 0.01:
                break
        return point


def front_gaps(env) -> tuple[float, float]:
    """The hand's clearance (m) at the shelf's front right now: its lowest geom over the floor it
    enters across (board plus lip) and its highest under the ceiling board, over the geoms
    whose world-aligned boxes overlap the lip's x span (inf when none does). Boxes bound the
    geoms, so both gaps are slight underestimates."""
    u = env.unwrapped
    m, d = u.model, u.data
    layer = u.world.shelf.layer(u.world.scene.objects[u.goal_index].layer)
    floor = layer.board_top_z + get_variant(u.world.scene.shelf_variant).lip_height
    x0, x1 = u.cfg.shelf_front_x, u.cfg.shelf_front_x + LIP_THICKNESS
    low = high = np.inf
    first = m.body("hand").id
    for g in u.world.robot.geoms:
        if m.geom_bodyid[g] < first:
            continue
        rot = d.geom_xmat[g].reshape(3, 3)
        centre, half = d.geom_xpos[g] + rot @ m.geom_aabb[g][:3], np.abs(rot) @ m.geom_aabb[g][3:]
        if centre[0] + half[0] >= x0 and centre[0] - half[0] <= x1:
            low = min(low, centre[2] - half[2] - floor)
            high = min(high, layer.ceiling_bottom_z - (centre[2] + half[2]))
    return float(low), float(high)


def lying_half_extents(obj, rotation: np.ndarray) -> tuple[float, float, float] | None:
    """Half sizes along world x, y and z of ``obj`` (a scene object) lying as ``rotation`` turns
    its body: the bounds of its box. None while it stands (tilted at most ``TIPPED_DEG``) or is
    round: its drawn footprint still holds. Planned upright, a toppled bottle put the palm
    inside it and the grasp above it."""
    if obj.category == "spherical" or rotation[2, 2] >= np.cos(np.radians(TIPPED_DEG)):
        return None
    half = np.asarray(obj.extents, dtype=float) / 2
    if obj.category == "cylinder":  # exact for a cylinder: its box would add the corners
        axis = rotation[:, 2]
        hx, hy, hz = half[0] * np.sqrt(1.0 - axis**2) + half[2] * np.abs(axis)
    else:
        hx, hy, hz = np.abs(rotation) @ half
    return float(hx), float(hy), float(hz)


def half_extents(category: str, extents, yaw: float) -> tuple[float, float]:
    """Half sizes along world x and y of the object's footprint (round objects ignore yaw)."""
    ex, ey = extents[0] / 2, extents[1] / 2
    if category in ("cylinder", "spherical"):
        r = max(ex, ey)
        return r, r
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    return c * ex + s * ey, s * ex + c * ey
