"""The agent's local-recovery and removal triggers, from what a real robot measures.

* ``SlipDetector``: a slip from the reduced (5,) fingertip forces.
* ``RemovalDetector``: a blocker lifted and held, from the fingertip forces and the joints.
* ``EffortCollisionDetector``: the arm pressing on something, from the joint efforts against
  what the robot's own dynamic model says the commanded motion needs.
* ``OracleCollisionDetector`` (also ``CollisionDetector``): the same decision from the
  simulator's exact robot-shelf contact force; the evaluator's truth, kept for diagnosis.

Defaults are calibrated against the simulator's truth by ``tools/calibrate_detectors.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

N_ARM = 7  # the arm's joints lead proprio, action and effort (sim.robot.JOINTS order)


def fingers_in_contact(tactile: np.ndarray, contact_force_n: float) -> int:
    """Fingertips whose reduced force is above ``contact_force_n``."""
    return int((np.asarray(tactile, dtype=float).reshape(-1) > contact_force_n).sum())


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
        fingers = self.fingers = fingers_in_contact(f, self.contact_force_n)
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


def _site_height_fk() -> Callable[[np.ndarray], float]:
    """Grasp-site height of joints (22,) on the robot's kinematic model, without a shelf."""
    from spacedex.expert.ik import ArmIK

    fk = ArmIK(None)
    return lambda q: float(fk.site_poses(np.asarray(q, np.float64))[0][2])


class RemovalDetector:
    """The blocker is lifted and held: a hold with the grasp site risen ``lift_m`` above its
    height where the hold began, on ``hold_steps`` consecutive control steps.

    A hold is at least ``min_fingers`` fingertips above ``contact_force_n`` (the slip
    detector's notion). The expert's side grasp often holds a blocker between the palm and the
    fingers' inner phalanges with one fingertip or none touching (10 of 20 train removals had
    fewer than 2 tips in contact when the simulator counted it held), so with
    ``grip_effort_nm`` and efforts given, a hand squeezing something also counts: the summed
    |effort| of the 15 hand joints at or above it (a position-servoed hand closed on nothing
    reaches its command and pushes with ~0). A hold survives ``gap_steps`` steps without
    contact (a tip's force flickers around the threshold while carried).

    ``update(tactile, proprio, effort=None)`` returns True on every step the condition holds,
    like the simulator's held event. Attributes for the log: ``holding``, ``rise`` (m since
    the hold began), ``lifted_run`` (consecutive steps risen and held), ``fingers``.

    Defaults (``tools/calibrate_detectors.py``, 16 blocked train scenes' expert removals and
    target grasps and 8 of the shipped checkpoint's removals): all 27 goal_held runs found,
    median 2 steps before goal_held, no fire with the goal lifted under 2 cm. The simulator's
    held event needs 1 s (20 steps) with the goal 4 cm up; the grasp site rises with it, so
    3 cm held for 20 steps lands on it. Without efforts 25 of the 27; with two fingertips
    and no efforts (the agent's slip-detector hold) 18.
    """

    def __init__(
        self,
        lift_m: float = 0.03,
        hold_steps: int = 20,
        contact_force_n: float = 0.05,
        min_fingers: int = 1,
        *,
        grip_effort_nm: float | None = 1.5,
        gap_steps: int = 0,
        site_height: Callable[[np.ndarray], float] | None = None,
    ) -> None:
        if lift_m <= 0 or hold_steps < 1 or min_fingers < 1 or gap_steps < 0:
            raise ValueError(
                f"RemovalDetector(lift_m={lift_m}, hold_steps={hold_steps}, "
                f"min_fingers={min_fingers}, gap_steps={gap_steps}): expected lift_m > 0, "
                "hold_steps >= 1, min_fingers >= 1, gap_steps >= 0"
            )
        self.lift_m, self.hold_steps = lift_m, hold_steps
        self.contact_force_n, self.min_fingers = contact_force_n, min_fingers
        self.grip_effort_nm, self.gap_steps = grip_effort_nm, gap_steps
        self._site_height = site_height
        self.reset()

    def reset(self) -> None:
        self.holding = False
        self.start_z: float | None = None  # grasp-site height where the current hold began
        self.rise = 0.0
        self.lifted_run = 0
        self.fingers = 0
        self._gap = 0

    def gripping(self, tactile: np.ndarray, effort: np.ndarray | None = None) -> bool:
        """A hold on this step, from the fingertips or (with ``grip_effort_nm``) the hand's
        effort."""
        self.fingers = fingers_in_contact(tactile, self.contact_force_n)
        if self.fingers >= self.min_fingers:
            return True
        if self.grip_effort_nm is None or effort is None:
            return False
        hand = np.abs(np.asarray(effort, dtype=float).reshape(-1)[N_ARM:])
        return bool(hand.sum() >= self.grip_effort_nm)

    def update(
        self, tactile: np.ndarray, proprio: np.ndarray, effort: np.ndarray | None = None
    ) -> bool:
        grip = self.gripping(tactile, effort)
        if grip:
            self._gap = 0
        elif self.holding and self._gap < self.gap_steps:
            self._gap += 1  # a short dropout keeps the hold and its start height
        else:
            self.reset()
            return False
        if self._site_height is None:
            self._site_height = _site_height_fk()
        z = self._site_height(proprio)
        if not self.holding:
            self.holding, self.start_z = True, z
        self.rise = z - float(self.start_z)
        self.lifted_run = self.lifted_run + 1 if grip and self.rise >= self.lift_m else 0
        return self.lifted_run >= self.hold_steps


class OracleCollisionDetector:
    """Arm-shelf contact from the simulator's exact contact force: too hard, or too long.
    The evaluator's truth (oracle ``contact``); a real robot has no such signal."""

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

    def trigger(self) -> dict[str, float]:
        return {"shelf_force": float(self.peak)}


CollisionDetector = OracleCollisionDetector  # the name the agent used before the oracle split


class FreeArmModel:
    """The robot alone (no shelf, no objects) on MuJoCo: one control period of a command from a
    measured state, and the grasp-site Jacobian. What the robot's own dynamic model predicts
    the servos push with when nothing is touched."""

    def __init__(self, cfg: Any = None, integrator: str = "implicitfast") -> None:
        import mujoco

        from spacedex.sim.config import SimConfig
        from spacedex.sim.robot import RobotIndex, add_robot

        cfg = cfg or SimConfig()
        spec = mujoco.MjSpec()
        spec.compiler.degree = False
        add_robot(spec, tuple(cfg.robot_base))
        spec.option.timestep = cfg.physics_dt
        # The simulator's rigid scenes use implicitfast; a scene with a deformable runs the
        # discrete integrator, which this model does not know of (up to ~7 N·m apart at speed,
        # measured): that is the model error a real arm's model has too.
        spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._kin = mujoco.MjData(self.model)
        self.robot = RobotIndex.from_model(self.model)
        self.n_substeps = int(cfg.n_substeps)
        self._jac = np.zeros((3, self.model.nv))
        self._mj = mujoco

    def predict_effort(self, q: np.ndarray, qvel: np.ndarray, command: np.ndarray) -> np.ndarray:
        """Actuator forces (22,) at the end of one control period holding ``command`` from
        joints ``q`` and velocities ``qvel`` (as the simulator reports them: the last substep's)."""
        mj, m, d, r = self._mj, self.model, self.data, self.robot
        d.qpos[r.qpos], d.qvel[r.qvel] = q, qvel
        d.ctrl[r.actuators] = command
        mj.mj_step(m, d, nstep=self.n_substeps)
        return d.actuator_force[r.actuators].copy()

    def site_force(self, q: np.ndarray, arm_torque: np.ndarray) -> np.ndarray:
        """The force (3,) at the grasp site that best explains ``arm_torque`` (7,) (least
        squares on J^T f = tau): an external push in N, exact where it acts at the hand."""
        mj, m, d, r = self._mj, self.model, self._kin, self.robot
        d.qpos[r.qpos] = q
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        mj.mj_jacSite(m, d, self._jac, None, r.grasp_site)
        jt = self._jac[:, r.qvel[:N_ARM]].T
        return np.linalg.lstsq(jt, np.asarray(arm_torque, float), rcond=None)[0]


class EffortCollisionDetector:
    """The arm pressing on something, from the joint efforts a real arm measures.

    Each step, the robot's own model (``FreeArmModel``: the robot alone, its position servos,
    gravity compensated as on the arm) predicts the efforts the last command needs from the
    previous measured state if nothing is touched; a link pressing on a board holds the arm
    back, and its servos then push harder than that (a position servo's effort is
    kp * (command - q) - kv * qdot: a stalled joint keeps the tracking error and loses the
    velocity that balanced it). The arm joints' excess effort is turned into the force at the
    hand that explains it best, in N (``force``). It fires when that force reaches
    ``threshold`` on ``persist_steps`` consecutive steps. With ``touch_threshold`` and tactile
    given, steps with a fingertip in contact (the hand on an object: its weight and the grasp's
    push read the same way) use that threshold instead.

    ``update(effort, command, proprio, qvel=None, tactile=None)``: ``effort`` (22,) measured
    after the step, ``command`` (22,) the joint targets sent for it, ``proprio``/``qvel`` (22,)
    measured after it. Without ``qvel`` velocities are differenced from the joints (coarser).
    The first update after ``reset`` only stores the state. Returns True on the step it fires,
    then starts over.

    Defaults (``tools/calibrate_detectors.py``): most strikes go from no contact to over 10 N
    within one 50 ms step (and often past the simulator's 25 N failure), so a second step of
    persistence loses a third of them; 12 N on one step found 54 of 58 contacts over 10 N in
    the step they began, at a per-step precision of 0.53. In rigid scenes it raised no false
    alarm; every false alarm was in a scene with a deformable, where the simulator integrates
    the arm with another integrator than this model's (fast free motion then reads up to
    ~30 N), or the hand pushing an object, which the estimate cannot tell from the shelf.
    """

    def __init__(
        self,
        threshold: float = 12.0,
        persist_steps: int = 1,
        *,
        touch_threshold: float | None = 20.0,
        contact_force_n: float = 0.05,
        cfg: Any = None,
        integrator: str = "implicitfast",
    ) -> None:
        if threshold <= 0 or persist_steps < 1:
            raise ValueError(
                f"EffortCollisionDetector(threshold={threshold}, persist_steps={persist_steps}): "
                "expected threshold > 0 N and persist_steps >= 1"
            )
        self.threshold, self.persist_steps = threshold, persist_steps
        self.touch_threshold, self.contact_force_n = touch_threshold, contact_force_n
        self.model = FreeArmModel(cfg, integrator)
        self._dt = self.model.n_substeps * float(self.model.model.opt.timestep)
        self._fired = {"force_n": 0.0, "steps": 0.0, "joint": -1.0, "residual_nm": 0.0}
        self.reset()

    def reset(self) -> None:
        """Start over; the next update only stores the state (call it after any steps the
        detector did not see, or the prediction would start from a stale state)."""
        self.run = 0
        self.peak = 0.0  # largest force of the current run
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self.force = 0.0  # N, estimated push at the hand on the last step
        self.residual = np.zeros(N_ARM)  # N·m, measured minus predicted arm efforts

    def measure(
        self,
        effort: np.ndarray,
        command: np.ndarray,
        proprio: np.ndarray,
        qvel: np.ndarray | None = None,
    ) -> float:
        """The estimated push (N) at the hand for this step; 0 on the first step."""
        q = np.asarray(proprio, np.float64).reshape(-1)
        prev = self._state
        if qvel is None:
            qd = np.zeros_like(q) if prev is None else (q - prev[0]) / self._dt
        else:
            qd = np.asarray(qvel, np.float64).reshape(-1)
        self._state = (q.copy(), qd.copy())
        if prev is None:
            self.force, self.residual = 0.0, np.zeros(N_ARM)
            return 0.0
        need = self.model.predict_effort(prev[0], prev[1], np.asarray(command, np.float64))
        self.residual = np.asarray(effort, np.float64).reshape(-1)[:N_ARM] - need[:N_ARM]
        self.force = float(np.linalg.norm(self.model.site_force(q, self.residual)))
        return self.force

    def update(
        self,
        effort: np.ndarray,
        command: np.ndarray,
        proprio: np.ndarray,
        qvel: np.ndarray | None = None,
        tactile: np.ndarray | None = None,
    ) -> bool:
        force = self.measure(effort, command, proprio, qvel)
        limit = self.threshold
        if (
            self.touch_threshold is not None
            and tactile is not None
            and fingers_in_contact(tactile, self.contact_force_n) > 0
        ):
            limit = self.touch_threshold
        if force < limit:
            self.run, self.peak = 0, 0.0
            return False
        self.run += 1
        self.peak = max(self.peak, force)
        if self.run < self.persist_steps:
            return False
        joint = int(np.abs(self.residual).argmax())
        self._fired = {
            "force_n": self.peak,
            "steps": float(self.run),
            "joint": float(joint),
            "residual_nm": float(self.residual[joint]),
        }
        self.run, self.peak = 0, 0.0  # starts over, the state kept: the next step is seen
        return True

    def trigger(self) -> dict[str, float]:
        """What the last firing saw, for the recovery log."""
        return dict(self._fired)
