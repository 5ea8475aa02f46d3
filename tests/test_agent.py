"""The agent on the real simulator with the sim planner and a tiny random SpaceDexPolicy;
recovery detectors on synthetic tactile/force sequences, and injected into a real episode.

Every run lends the agent only the oracles its config names (``robot.oracles(cfg.oracles)``);
what happened is read from the evaluator's side (``robot.judge``, or ``run_trial``'s record)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spacedex.agent import (
    DEFAULT_ORACLES,
    PLACE_ASIDE_MARK,
    REMOVED,
    AgentConfig,
    Oracles,
    SpaceDexAgent,
)
from spacedex.agent.shelf import ShelfKnowledge
from spacedex.detectors import CollisionDetector, SlipDetector
from spacedex.errors import ConfigError, InputError
from spacedex.evaluation.policies import load_eval_policy
from spacedex.evaluation.seeds import trial_spec
from spacedex.evaluation.sim_robot import SimOracles, SimRobot
from spacedex.evaluation.trial import run_trial
from spacedex.expert.ik import ArmIK
from spacedex.robot_interface import RobotInterface
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv
from spacedex.sim.robot import home_qpos
from spacedex.sim.shelf import NOMINAL, ShelfDescription

TINY = {
    "image_size": 28, "vision_width": 32, "vision_layers": 1, "vision_heads": 2,
    "mask_channels": 8, "d_model": 32, "xattn_heads": 2, "dit_layers": 1, "dit_heads": 2,
    "wrist_layers": 1, "num_inference_steps": 2, "n_action_steps": 4,
}  # fmt: skip
SPEC = trial_spec("unseen", 100_000, 1)  # planned at 32 px: remove a blocker, then grasp


def run(agent: SpaceDexAgent, robot: SimRobot, **kw):
    """One episode, the agent lent exactly the oracles its config names."""
    return agent.run(robot, oracles=robot.oracles(agent.cfg.oracles), **kw)


def slip() -> SlipDetector:
    c = AgentConfig()
    return SlipDetector(c.contact_force_n, c.hold_min_fingers, c.hold_min_steps, c.slip_drop_ratio)


# -- detectors on synthetic signals ------------------------------------------------------------


def test_slip_fires_on_force_collapse_while_held():
    d = slip()
    held = np.array([1.2, 0.9, 1.0, 0.0, 0.0])
    fired = [d.update(held) for _ in range(5)]
    assert not any(fired) and d.held and d.peak == pytest.approx(3.1)
    assert not d.update(held * 0.5)  # loosening, above 30 % of the peak
    assert d.update(np.array([0.3, 0.0, 0.1, 0.0, 0.0]))  # collapse: 0.4 N < 0.3 * 3.1
    assert not d.held  # starts over
    assert not any(d.update(np.zeros(5)) for _ in range(5))


def test_slip_ignores_brushes_and_single_finger_contact():
    d = slip()
    brush = [np.array([0.5, 0.5, 0, 0, 0])] * 2 + [np.zeros(5)] * 3  # two steps: no hold yet
    assert not any(d.update(f) for f in brush)
    one = [np.array([2.0, 0, 0, 0, 0])] * 6 + [np.zeros(5)]  # one finger never forms a hold
    assert not any(d.update(f) for f in one)
    ramp = [np.array([x, x, x, 0, 0]) for x in np.linspace(0.1, 2.0, 10)]
    assert not any(d.update(f) for f in ramp)  # rising force is never a slip


def test_collision_detector_force_and_persistence():
    d = CollisionDetector(force_n=10.0, persist_steps=4)
    assert not d.update(3.0, ("shelf_contact",))
    assert d.update(12.0, ("shelf_contact",))  # hard hit
    d.reset()
    seq = [1.0, 1.0, 1.0, 1.0]
    assert [d.update(f) for f in seq] == [False, False, False, True]  # lasting contact
    assert not any(d.update(f) for f in [1.0, 0.0, 1.0, 0.0, 1.0, 0.0])  # intermittent


# -- the agent on the real env -------------------------------------------------------------------


@pytest.fixture(scope="module")
def env():
    e = TieredShelfGraspEnv(SimConfig(image_size=32, max_steps=16), render_mode="rgb_array")
    yield e
    e.close()


@pytest.fixture(scope="module")
def policy(env):
    return load_eval_policy("random:cpu", TINY, env)


def test_full_short_trial_writes_a_valid_record(env, policy, tmp_path):
    agent = SpaceDexAgent(policy, AgentConfig(planner="cpu", remove_max_steps=6))
    rec = run_trial(SPEC, env, agent, "tiny", video_path=tmp_path / "t.mp4")
    json.dumps(rec)  # JSON-ready
    assert rec["trial_id"] == SPEC.trial_id and rec["scene_seed"] == SPEC.scene_seed
    assert (rec["category"], rec["layer"]) == (SPEC.category, SPEC.layer)
    assert rec["plan_type"] == "plan" and rec["chosen_view"] in ("left", "front", "right")
    kinds = [s["kind"] for s in rec["subtasks"]]
    assert kinds[-1] == "grasp" and all(k == "remove" for k in kinds[:-1])
    assert 0 < rec["steps"] <= 16 and rec["policy_s"] > 0
    assert rec["success"] is False and rec["failure"] is not None
    began = rec["subtasks"][-1]["outcome"] not in ("skipped", "not_started")
    assert (rec["target_moved_m"] is not None) == began  # a blocked scene
    placed = any(s["outcome"] in REMOVED for s in rec["subtasks"][:-1])
    assert (rec["target_moved_at_aside_m"] is not None) == (began and placed)
    assert (tmp_path / "t.mp4").stat().st_size > 0
    assert isinstance(SimRobot(env), RobotInterface)


def test_policy_sees_tracked_mask_on_the_chosen_view_only(env, policy):
    seen = []

    class Spy:
        cfg = policy.cfg

        def predict_chunk(self, obs, seed=None):
            seen.append(obs)
            return policy.predict_chunk(obs, seed=seed)

    robot = SimRobot(env)
    robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    result = run(
        SpaceDexAgent(Spy(), AgentConfig(planner="cpu", remove_max_steps=4)), robot, seed=1
    )
    v = ("left", "front", "right").index(result.chosen_view)
    first = seen[0]
    assert first["view"] == v and first["head_mask"][v].any()
    assert not np.delete(first["head_mask"], v, axis=0).any()


class InjectedHold(SimRobot):
    """The real env, with the fingertips reporting a three-finger hold from step ``at`` on,
    for ``steps`` steps and then nothing (a slip), or for good with ``steps=None``."""

    def __init__(self, env, at: int, steps: int | None = None) -> None:
        super().__init__(env)
        self.at, self.steps, self.n = at, steps, 0
        self.actions: list[np.ndarray] = []

    def apply(self, action):
        self.actions.append(np.asarray(action, float))
        self.n += 1
        return super().apply(action)

    def observe(self):
        obs = dict(super().observe())
        if self.n >= self.at and (self.steps is None or self.n < self.at + self.steps):
            obs["tactile"] = np.array([1.0, 1.0, 1.0, 0.0, 0.0], np.float32)
        elif self.n >= self.at:
            obs["tactile"] = np.zeros(5, np.float32)
        return obs


def _long_env():
    # No terminal shelf collision, so the episode lasts long enough to recover.
    cfg = SimConfig(image_size=32, max_steps=30, collision_force_n=1e9)
    return TieredShelfGraspEnv(cfg)


def test_slip_triggers_regrasp_and_opens_the_hand(policy):
    e = _long_env()
    try:
        robot = InjectedHold(e, at=2, steps=4)
        robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        cfg = AgentConfig(planner="cpu", max_backoffs=0, remove_max_steps=25, regrasp_open_steps=4)
        result = run(SpaceDexAgent(policy, cfg), robot, seed=0)
    finally:
        e.close()
    regrasps = [r for r in result.recoveries if r.kind == "regrasp"]
    assert regrasps, result.recoveries
    r = regrasps[0]
    assert r.step == 2 + 4 and r.trigger["peak_force"] == pytest.approx(3.0)
    assert r.steps_used == 4
    opened = robot.actions[r.step + r.steps_used - 1]
    np.testing.assert_allclose(opened[7:], home_qpos()[7:], atol=1e-9)  # hand fully open
    assert len(regrasps) <= cfg.max_regrasps


def test_a_blocker_held_when_the_removal_budget_ends_is_still_placed_aside(policy):
    # 8 steps of removal and 123 of place-aside; the target's grasp then runs a few chunks.
    e = TieredShelfGraspEnv(SimConfig(image_size=32, max_steps=141, collision_force_n=1e9))
    # The place-aside with both of its optional smoothings on.
    cfg = AgentConfig(
        planner="cpu", max_backoffs=0, remove_max_steps=8, aside_turn_home=True,
        aside_max_joint_step=0.1,
    )  # fmt: skip
    try:
        held = InjectedHold(e, at=2)
        held.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        result = run(SpaceDexAgent(policy, cfg), held, seed=0)
        plain = SimRobot(e)
        plain.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        without = run(SpaceDexAgent(policy, cfg), plain, seed=0)
    finally:
        e.close()
    removal, target = result.subtasks[0], result.subtasks[-1]
    assert removal.outcome == "done_at_limit", (removal, result.steps)
    assert removal.steps > cfg.remove_max_steps
    # Every step past the removal's budget is the place-aside's, and counted as scripted.
    assert removal.scripted_steps == removal.steps - cfg.remove_max_steps
    assert target.scripted_steps == 0
    assert target.outcome not in ("not_started", "skipped")
    # The place-aside ends at home: the target's grasp starts where the demos start.
    np.testing.assert_allclose(held.actions[removal.steps - 1], home_qpos(), atol=1e-9)
    # Along its IK lines no arm joint is commanded more than the cap per step (the joint
    # blend home at the end is not capped).
    lines = slice(cfg.remove_max_steps - 1, removal.steps - cfg.aside_segment_steps)
    aside = np.stack(held.actions[lines])[:, :7]
    assert np.abs(np.diff(aside, axis=0)).max() <= cfg.aside_max_joint_step + 1e-9
    # Without a hold the budget ends the removal (then the retreat), and the target's grasp
    # begins.
    assert without.subtasks[0].outcome == "not_removed"
    assert without.subtasks[0].steps > cfg.remove_max_steps
    assert without.subtasks[0].scripted_steps == without.subtasks[0].steps - cfg.remove_max_steps
    assert without.subtasks[-1].outcome not in ("not_started", "skipped")


class Reach:
    """A controller that only ever asks for one joint target (no learning, for the agent's
    own motions)."""

    def __init__(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, float)

    def predict_chunk(self, obs):
        return np.tile(self.q, (16, 1))


def test_an_abandoned_removal_retreats_home_with_the_hand_open():
    # The controller reaches the hand 30 cm forward, to the shelf's front, and never lifts the
    # blocker: the budget of 40 steps abandons the removal. The hand opens where the arm is,
    # pulls straight back out of the shelf and ends at home.
    e = TieredShelfGraspEnv(SimConfig(image_size=32, max_steps=200, collision_force_n=1e9))
    cfg = AgentConfig(planner="cpu", max_backoffs=0, remove_max_steps=40)  # retreat: default
    try:
        robot = InjectedHold(e, at=10**6)  # never reports a hold
        robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        ik = ArmIK()
        home = home_qpos()
        _, rot = ik.site_poses(home)
        reach = ik.solve(home, np.array([0.30, -0.10, 0.60]), rot).q
        reach[7:] += 0.4  # fingers half closed, as at a blocker
        result = run(SpaceDexAgent(Reach(reach), cfg), robot, seed=0)
    finally:
        e.close()
    removal, target = result.subtasks[0], result.subtasks[-1]
    assert removal.outcome == "not_removed", removal
    actions = np.stack(robot.actions)
    first = cfg.remove_max_steps + cfg.regrasp_open_steps  # the first pull-out command
    opened = actions[first - 1]
    np.testing.assert_allclose(opened[7:], home_qpos()[7:], atol=1e-9)  # hand open first
    # Then straight back out: the commanded grasp site keeps its y and height (1 cm up)
    # until it is aside_pullout_x in front of the shelf.
    start = ik.site_poses(opened)[0]
    # The agent knows the shelf by its description (no oracle "shelf"): the nominal one's front.
    front = ShelfKnowledge(cfg.shelf_description, Oracles(), {}).front_x - cfg.aside_pullout_x
    assert start[0] > front + 0.02, start  # the reach got the hand forward
    n = int(np.ceil(np.linalg.norm([start[0] - front, 0.01]) / cfg.aside_step_m))
    sites = ik.site_poses(actions[first : first + n])[0]
    assert np.all(np.diff(sites[:, 0]) < 0) and sites[-1, 0] == pytest.approx(front, abs=5e-3)
    np.testing.assert_allclose(sites[:, 1], start[1], atol=5e-3)
    assert np.all(np.abs(sites[:, 2] - start[2]) < 0.015)
    np.testing.assert_allclose(actions[removal.steps - 1], home, atol=1e-9)
    assert target.outcome not in ("not_started", "skipped")


def test_a_removal_that_ends_during_the_scripted_place_aside_says_so(policy):
    # The hold is reported at step 2, the budget ends the removal at 8, and the trial's 40
    # steps run out during the place-aside (about 100 steps): not the policy's failure.
    e = TieredShelfGraspEnv(SimConfig(image_size=32, max_steps=40, collision_force_n=1e9))
    try:
        held = InjectedHold(e, at=2)
        held.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        # No back-off: the random policy's jerks read as a push on the sensed efforts (12.8 N
        # at step 6, nothing touched), and a back-off would start the hold over.
        cfg = AgentConfig(planner="cpu", remove_max_steps=8, max_backoffs=0)
        result = run(SpaceDexAgent(policy, cfg), held, seed=0)
    finally:
        e.close()
    removal = result.subtasks[0]
    assert removal.outcome == "aside_failed" and removal.steps > 8, removal
    assert result.subtasks[-1].outcome == "skipped"
    assert held.judge.info["is_success"] is False


class HitOracles(SimOracles):
    """The simulator's truth, but the "contact" oracle reports a 40 N shelf hit on the robot's
    ``at``-th step (the agent asks for it after each step)."""

    def __init__(self, robot: InjectedHit, *args) -> None:
        super().__init__(*args)
        self._robot = robot

    def _get(self, name, *args):
        if name == "contact" and self._robot.n == self._robot.at:
            return 40.0, True
        return super()._get(name, *args)


class InjectedHit(SimRobot):
    """The real env, with the exact shelf contact force (oracle "contact") reporting a hit
    after step ``at``; records the measured arm joints before each step and the commands."""

    def __init__(self, env, at: int) -> None:
        super().__init__(env)
        self.at, self.n = at, 0
        self.arms: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def oracles(self, enabled):
        return HitOracles(self, self._env, self.judge, lambda: self._raw, tuple(enabled))

    def apply(self, action):
        self.arms.append(np.asarray(self.observe()["proprio"], float)[:7])
        self.actions.append(np.asarray(action, float))
        fb = super().apply(action)
        self.n += 1
        return fb


def test_shelf_hit_triggers_backoff_along_the_recent_path(policy):
    e = _long_env()
    try:
        robot = InjectedHit(e, at=5)
        robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        cfg = AgentConfig(
            planner="cpu", max_regrasps=0, backoff_steps=3, contact_persist_steps=1000,
            oracles=(*DEFAULT_ORACLES, "contact"),
        )  # fmt: skip
        result = run(SpaceDexAgent(policy, cfg), robot, seed=0)
    finally:
        e.close()
    assert result.oracles == cfg.oracles
    backoffs = [r for r in result.recoveries if r.kind == "backoff"]
    assert backoffs and backoffs[0].step == 5 and backoffs[0].trigger["shelf_force"] == 40.0
    # The next actions revisit the arm positions measured before steps 5, 4, 3, 2 (newest first).
    replay = [a[:7] for a in robot.actions[5 : 5 + backoffs[0].steps_used]]
    expected = robot.arms[4:0:-1][: len(replay)]
    for got, want in zip(replay, expected, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-6)


def test_bad_policies_are_refused(env):
    with pytest.raises(InputError, match="no predict_chunk"):
        SpaceDexAgent(object())


def _expert_run(oracles: tuple[str, ...]) -> tuple[dict, SimRobot]:
    """Train scene 23 (a bottle with a blocker in the hand's lane) with the scripted expert as
    the controller (oracle "policy": it is pointed at what the agent's mask covers)."""
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=400))
    try:
        robot = SimRobot(env)
        _, info = robot.reset(seed=23, options={"split": "train"})
        assert [b[1] for b in info["blockers"]] == ["beside"]
        expert = load_eval_policy("expert", {}, env)
        # 32 px without depth: the nominal shelf (the agent measures it only from head depth).
        cfg = AgentConfig(planner="sim", oracles=oracles, shelf_description="nominal")
        agent = SpaceDexAgent(expert, cfg)
        return run(agent, robot, seed=23).to_dict(), robot
    finally:
        env.close()


def test_agent_with_the_expert_removes_the_blocker_then_grasps_the_target():
    """The agent plans with the sim back-end, runs the scripted expert on the blocker, senses
    the removal itself (RemovalDetector: no oracle "removal"), places the blocker aside, then
    grasps the target; the evaluator judges the trial a success."""
    # At 32 px the renderer's masks (oracle "masks"): the learned segmenter's crops are 48 px.
    result, robot = _expert_run(("planner", "masks", "policy", "contact"))
    assert [(s["kind"], s["outcome"]) for s in result["subtasks"]] == [
        ("remove", "done"),
        ("grasp", "ended"),
    ]
    assert "removal" not in result["oracles"]
    assert result["recoveries"] == []
    assert robot.judge.info["is_success"] is True


def test_the_experts_trial_succeeds_with_every_control_signal_sensed():
    """The test above without oracle "contact" either: the sensed removal ends ``done`` and no
    back-off fires on a step without robot-shelf contact (at 12 N the effort detector fired
    in the target's grasp on such a step, and the replay under the stepwise expert led into
    a real strike; the agent's 20/30 N defaults do not)."""
    result, robot = _expert_run(("planner", "masks", "policy"))
    assert [(s["kind"], s["outcome"]) for s in result["subtasks"]] == [
        ("remove", "done"),
        ("grasp", "ended"),
    ]
    for r in result["recoveries"]:
        if r["kind"] == "backoff":
            assert robot.judge.steps[r["step"] - 1]["shelf_force"] > 0.0, r  # a real contact
    assert robot.judge.info["is_success"] is True


class RamPolicy:
    """Drives the arm 0.05 rad per step towards joints with the grasp site inside board 2."""

    def __init__(self, goal: np.ndarray) -> None:
        self.goal = goal

    def predict_chunk(self, obs):
        q = np.asarray(obs["proprio"], float)
        return np.stack([q + np.clip(self.goal - q, -0.05 * k, 0.05 * k) for k in range(1, 9)])


def _ram_run(guard: bool, max_backoffs: int = 0, **sim) -> tuple[dict, SimRobot]:
    env = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False, max_steps=90, **sim))
    try:
        robot = SimRobot(env)
        obs, _ = robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        board = env.unwrapped.world.shelf.layer(2).board_top_z
        fingers_forward = np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]]).astype(float)
        goal = (
            ArmIK(None, env.unwrapped.cfg)
            .solve(
                obs["proprio"], np.array([0.5, 0.0, board - 0.03]), fingers_forward, iterations=300
            )
            .q
        )
        cfg = AgentConfig(
            planner="cpu",
            max_backoffs=max_backoffs,
            remove_max_steps=90,
            shelf_guard=guard,
            shelf_description="nominal",  # no depth rendered, so none to measure the shelf from
        )
        return run(SpaceDexAgent(RamPolicy(goal), cfg), robot, seed=0).to_dict(), robot
    finally:
        env.close()


def test_the_shelf_guard_turns_a_strike_into_a_stop():
    (hit, struck), (guarded, held) = _ram_run(False), _ram_run(True)
    assert struck.judge.info["failure"] == "shelf_collision" and hit["guarded_steps"] == 0
    assert held.judge.info["failure"] != "shelf_collision", guarded["subtasks"]
    assert guarded["guarded_steps"] > 10  # it held the arm back, step after step
    assert max(s["shelf_force"] for s in held.judge.steps) < 1.0


def test_the_sensed_back_off_fires_from_the_joint_efforts_when_the_arm_rams_a_board():
    # No guard, no oracle "contact": the push the arm's efforts show beyond what the commanded
    # motion needs triggers the back-off.
    # The strike goes from 0 to ~58 N in one control step, which the simulator's default
    # collision_force_n ends the episode on, before any detector reading the step after it
    # could act: the shelf is made unbreakable here, so the arm keeps pressing.
    result, robot = _ram_run(False, max_backoffs=3, collision_force_n=1e9)
    assert "contact" not in result["oracles"]
    backoffs = [r for r in result["recoveries"] if r["kind"] == "backoff"]
    assert backoffs, (result["recoveries"], robot.judge.info["failure"])
    first = backoffs[0]
    assert first["trigger"]["force_n"] >= AgentConfig().backoff_push_n
    # It fired on the strike itself: the first step the evaluator saw the arm on the shelf.
    struck = next(i for i, s in enumerate(robot.judge.steps) if s["shelf_force"] > 0)
    assert first["step"] == struck + 1 and first["steps_used"] > 0


def test_the_shelf_is_known_by_its_description_unless_oracle_shelf(env, policy):
    robot = SimRobot(env)
    robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    variant = env.unwrapped.world.scene.shelf_variant
    sensed = ShelfKnowledge(NOMINAL, robot.oracles(DEFAULT_ORACLES), {})
    assert sensed.exact is None
    model = sensed.model()
    assert isinstance(model, ShelfDescription) and model.name == NOMINAL
    exact = ShelfKnowledge(NOMINAL, robot.oracles((*DEFAULT_ORACLES, "shelf")), {})
    assert exact.exact == exact.model() == variant
    # The agent's own: the guard plans against the nominal shelf unless the oracle is on.
    for oracles, want in ((DEFAULT_ORACLES, None), ((*DEFAULT_ORACLES, "shelf"), variant)):
        agent = SpaceDexAgent(
            policy, AgentConfig(planner="cpu", remove_max_steps=2, shelf_guard=True,
                                retreat_abandoned=False, oracles=oracles)
        )  # fmt: skip
        robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        result = run(agent, robot, seed=0)
        assert result.steps > 0 and agent._shelf.exact == want


def test_a_goal_vector_policy_is_told_each_subtasks_goal(env):
    """Measured once per sub-task from depth and the tracked mask: the blocker's, then the
    target's point (near its centre), category and (``goal_shelf``) the floor of its bay."""
    from spacedex.data.schema import CATEGORIES
    from spacedex.sim.shelf import get_variant

    overrides = {**TINY, "goal_vector": True, "goal_shelf": True}
    goal_policy = load_eval_policy("random:cpu", overrides, env)
    seen: list[tuple[str, np.ndarray]] = []

    class Spy:
        cfg = goal_policy.cfg

        def predict_chunk(self, obs, seed=None):
            seen.append((obs["instruction"], obs["goal"].copy()))
            return goal_policy.predict_chunk(obs, seed=seed)

    robot = SimRobot(env)
    robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    u = env.unwrapped
    start = {o.name: (u.data.xipos[b].copy(), o) for o, b in
             zip(u.world.scene.objects, u.world.object_body_ids, strict=True)}  # fmt: skip
    # No retreat: it would spend the short episode's steps before the target's sub-task.
    # goal_shelf: the bay comes from the scene's exact shelf (oracle "shelf").
    cfg = AgentConfig(
        planner="cpu", remove_max_steps=4, retreat_abandoned=False,
        oracles=("planner", "masks", "depth", "shelf"),
    )  # fmt: skip
    agent = SpaceDexAgent(Spy(), cfg)
    run(agent, robot, seed=1)
    # Each sub-task's instruction names its object (the sim planner's names are the scene's).
    object_of = {t.instruction: t.object for t in agent.last_plan.subtasks}
    names = list(dict.fromkeys(object_of[i] for i, _ in seen))
    assert len(names) >= 2  # a blocker, then the target
    assert names[-1] == u.world.scene.objects[0].name
    for name in names:
        goals = np.array([g for i, g in seen if object_of[i] == name])
        assert np.ptp(goals, axis=0).max() == 0  # one measurement per sub-task
        centre, obj = start[name]
        assert np.linalg.norm(goals[0][:3] - centre) < 0.08
        assert goals[0][7 + CATEGORIES.index(obj.category)] == 1
        lip = get_variant(u.world.scene.shelf_variant).lip_height
        assert goals[0][11] == pytest.approx(u.world.shelf.layer(obj.layer).board_top_z + lip)


class BlindDepth(SimRobot):
    """The real env with a depth camera that measures nothing (every pixel 0)."""

    def observe(self):
        obs = dict(super().observe())
        obs["head_depth"] = np.zeros_like(obs["head_depth"])
        return obs


def test_a_goal_vector_policy_reads_the_sensed_depth_and_its_holes_end_the_subtask(env, policy):
    """Without oracle "depth" the goal comes from the robot's own head depth: a mask with no
    valid depth under it is handled as a lost mask, the reason recorded."""
    assert policy.cfg.goal_vector
    cfg = AgentConfig(planner="cpu", remove_max_steps=4, oracles=("planner", "masks"))
    robot = BlindDepth(env)
    robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    result = run(SpaceDexAgent(policy, cfg), robot, seed=1)
    assert result.steps == 0 and result.subtasks
    for sub in result.subtasks:
        assert sub.outcome == "mask_lost" and "has a valid depth" in sub.error
    seeing = SimRobot(env)
    seeing.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    assert run(SpaceDexAgent(policy, cfg), seeing, seed=1).steps > 0


class HiddenOracles(SimOracles):
    """The simulator's truth with the target (object 0) hidden from head view ``view`` after
    the robot's step ``at``, in everything the sim planner and the sim masks read (the
    renderer's segmentation, the scene's objects), as when a blocker that was pushed but not
    lifted covers it there."""

    def __init__(self, robot: HiddenInView, *args) -> None:
        super().__init__(*args)
        self._robot = robot

    def _hide(self, seg: np.ndarray) -> np.ndarray:
        return np.where(seg == 0, -1, seg) if self._robot.n >= self._robot.at else seg

    def _get(self, name, *args):
        import dataclasses

        out = super()._get(name, *args)
        view = self._robot.view
        if name == "masks" and args[0] == view:
            return self._hide(np.asarray(out))
        if name == "planner":
            views = dict(out.views)
            views[view] = dataclasses.replace(views[view], seg=self._hide(views[view].seg))
            return dataclasses.replace(out, views=views)
        return out


class HiddenInView(SimRobot):
    def __init__(self, env, view: str, at: int) -> None:
        super().__init__(env)
        self.view, self.at, self.n = view, at, 0

    def oracles(self, enabled):
        return HiddenOracles(self, self._env, self.judge, lambda: self._raw, tuple(enabled))

    def apply(self, action):
        self.n += 1
        return super().apply(action)


def test_a_target_hidden_in_its_planned_view_is_relocated_in_another(env, policy):
    # No back-off: the random policy's jerks read as a push on the sensed efforts (12.0 N at
    # step 8, nothing touched), a recovery this test is not about.
    # The target is hidden in the renderer's segmentation, so the masks are oracle "masks".
    cfg = AgentConfig(
        planner="cpu",
        remove_max_steps=4,
        retreat_abandoned=False,
        max_backoffs=0,
        oracles=("planner", "masks"),
    )
    robot = SimRobot(env)
    robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    planned = run(SpaceDexAgent(policy, cfg), robot, seed=1).chosen_view

    def run_hidden(relocate: bool):
        hidden = HiddenInView(env, planned, at=2)  # during the removal
        hidden.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        agent = SpaceDexAgent(policy, cfg.override(relocate_lost_target=relocate))
        return run(agent, hidden, seed=1)

    off, on = run_hidden(False), run_hidden(True)
    assert off.chosen_view == on.chosen_view == planned
    assert off.subtasks[-1].outcome == "mask_lost" and off.recoveries == []
    target = on.subtasks[-1]
    assert target.outcome != "mask_lost" and target.steps > 0
    assert target.view != planned  # tracked in a view where the target is still seen
    (rec,) = on.recoveries
    assert (rec.kind, rec.object, rec.trigger["found"]) == ("relocate", target.object, 1.0)
    assert on.planner_s > off.planner_s


def test_reobserve_target_plans_again_before_the_targets_grasp(env, policy):
    cfg = AgentConfig(
        planner="cpu", remove_max_steps=4, retreat_abandoned=False, max_backoffs=0,
        oracles=("planner", "masks"),
    )  # fmt: skip
    robot = SimRobot(env)

    def go(reobserve: bool):
        robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        agent = SpaceDexAgent(policy, cfg.override(reobserve_target=reobserve))
        return run(agent, robot, seed=1), agent

    (off, _), (on, agent) = go(False), go(True)
    assert len(on.subtasks) >= 2  # a blocked scene: a removal, then the target
    assert [r.kind for r in off.recoveries] == []
    (rec,) = [r for r in on.recoveries if r.kind == "reobserve"]
    target = on.subtasks[-1]
    assert (rec.subtask, rec.object, rec.trigger["found"]) == (
        len(on.subtasks) - 1,
        target.object,
        1.0,
    )
    assert rec.step == target.first_step  # before the target's first action
    assert on.planner_s > off.planner_s
    assert agent._trackers[-1] is not None and agent._trackers[-1].mask.any()


class Lifter:
    """Asks for one posture, then for one 6 cm higher, chunk by chunk in turn: a lift that keeps
    dropping back, as the policy's does."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.poses, self.calls = (low, high), 0

    def predict_chunk(self, obs):
        q = self.poses[self.calls % 2]
        self.calls += 1
        return np.tile(q, (16, 1))


# The Lifter's 6 cm under an injected hold is what the agent's own RemovalDetector reads as a
# blocker lifted and held (removal_lift_m = 3 cm): the tests of the lift hold below ask for
# 10 cm, so that only the mechanisms they test end the removal.
NO_SENSED_REMOVAL = 0.1


def _lift_at_home(cfg: AgentConfig, max_steps: int):
    """Run the agent on SPEC with a ``Lifter`` between home and 6 cm above it, the fingertips
    reporting a three-finger hold throughout: (result, robot, lifter)."""
    ik = ArmIK()
    home = home_qpos()
    pos, rot = ik.site_poses(home)
    high = ik.solve(home, pos + np.array([0.0, 0.0, 0.06]), rot).q
    e = TieredShelfGraspEnv(SimConfig(image_size=32, max_steps=max_steps, collision_force_n=1e9))
    try:
        robot = InjectedHold(e, at=0)
        robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
        lifter = Lifter(home, high)
        result = run(SpaceDexAgent(lifter, cfg), robot, seed=0)
    finally:
        e.close()
    return result, robot, lifter


def test_hold_lift_holds_the_command_once_the_hand_has_risen_while_touching():
    ik = ArmIK()
    home = home_qpos()
    pos = ik.site_poses(home)[0]

    def lift(hold_lift_m: float):
        cfg = AgentConfig(planner="cpu", hold_lift_m=hold_lift_m, removal_lift_m=NO_SENSED_REMOVAL)
        result, robot, lifter = _lift_at_home(cfg, max_steps=80)
        end = ik.site_poses(robot.observe()["proprio"])[0]
        return result.subtasks[0], np.stack(robot.actions), lifter, end

    task, actions, lifter, end = lift(0.045)
    calls, high = lifter.calls, lifter.poses[1]
    assert task.lift_held_from is not None and 16 < task.lift_held_from <= 32  # the 2nd chunk
    np.testing.assert_array_equal(actions[task.lift_held_from - 1 :], np.broadcast_to(
        high, actions[task.lift_held_from - 1 :].shape))  # fmt: skip
    assert calls == 2 and len(actions) == 80  # the policy was not asked again
    assert end[2] - pos[2] > 0.045  # and the hand stayed up
    task, actions, lifter, end = lift(0.0)
    assert task.lift_held_from is None and lifter.calls == 5 and end[2] - pos[2] < 0.045
    np.testing.assert_array_equal(actions[32:48], np.broadcast_to(home, (16, len(home))))


def test_aside_on_hold_carries_a_lifted_blocker_out_at_once():
    home = home_qpos()

    def carry(aside_on_hold: bool):
        cfg = AgentConfig(
            planner="cpu", hold_lift_m=0.045, remove_max_steps=60, aside_on_hold=aside_on_hold,
            removal_lift_m=NO_SENSED_REMOVAL,
        )  # fmt: skip
        result, robot, _ = _lift_at_home(cfg, max_steps=200)
        return result.subtasks, np.stack(robot.actions)

    (removal, target), actions = carry(True)
    assert removal.outcome == "done_on_hold" and removal.lift_held_from is not None
    # The place-aside starts on the step the hold engaged (no held steps before it), ends at
    # home, and leaves the target's grasp more of the trial than waiting for the limit does.
    assert not np.allclose(actions[removal.lift_held_from], actions[removal.lift_held_from - 1])
    np.testing.assert_allclose(actions[removal.steps - 1], home, atol=1e-9)
    assert target.outcome not in ("not_started", "skipped")
    (waited, _), _ = carry(False)
    assert waited.outcome == "done_at_limit" and waited.lift_held_from == removal.lift_held_from
    assert removal.steps < waited.steps - 20


def test_the_sensed_removal_ends_on_a_hold_lifted_by_the_hand():
    # Without the oracle "removal", the agent's RemovalDetector ends the removal once the hold
    # has risen removal_lift_m for removal_hold_steps steps: long before its budget, in the
    # Lifter's second chunk (16 steps at home, then up 6 cm); the place-aside then runs.
    # 10 steps risen: the Lifter holds each height for one 16-step chunk.
    cfg = AgentConfig(planner="cpu", max_backoffs=0, removal_hold_steps=10)
    assert "removal" not in cfg.oracles
    result, robot, lifter = _lift_at_home(cfg, max_steps=60)
    removal, target = result.subtasks
    assert removal.outcome == "aside_failed", removal  # the 60 steps end in the place-aside
    policy_steps = removal.steps - removal.scripted_steps
    assert 16 + cfg.removal_hold_steps <= policy_steps <= 32 and lifter.calls == 2
    assert robot.judge.moved_at_mark(0, PLACE_ASIDE_MARK) is not None
    assert target.outcome == "skipped"


def test_aside_on_hold_needs_the_lift_hold():
    with pytest.raises(ConfigError, match="aside_on_hold"):
        AgentConfig(aside_on_hold=True)


def test_behind_the_shelf_guard_the_place_aside_still_ends_at_home():
    # The guard's rate limit (0.1 rad per step) once clipped the 20-step blend home, and the
    # target's grasp started with the arm up to 3.4 rad from home.
    home = home_qpos()
    cfg = AgentConfig(
        planner="cpu", hold_lift_m=0.045, remove_max_steps=60, shelf_guard=True,
        removal_lift_m=NO_SENSED_REMOVAL,
    )  # fmt: skip
    result, robot, _ = _lift_at_home(cfg, max_steps=220)
    removal, target = result.subtasks
    assert removal.outcome == "done_at_limit" and target.outcome not in ("not_started", "skipped")
    # Marked as the carry began (object 0: the target).
    assert robot.judge.moved_at_mark(0, PLACE_ASIDE_MARK) is not None
    actions = np.stack(robot.actions)
    np.testing.assert_allclose(actions[removal.steps - 1, :7], home[:7], atol=1e-3)
    blend = actions[removal.steps - cfg.aside_segment_steps : removal.steps, :7]
    assert np.abs(np.diff(blend, axis=0)).max() <= cfg.shelf_guard_max_step + 1e-6


def test_sim_robot_reports_how_a_target_was_disturbed_before_its_grasp(env):
    import mujoco

    robot = SimRobot(env)
    robot.reset(seed=SPEC.scene_seed, options=SPEC.reset_options())
    judge, u = robot.judge, env.unwrapped
    assert judge.moved_at_mark(0, "subtask_1") is None  # its grasp has not begun
    # Tip the target (object 0) onto its side in place, as a removal that knocks it over would.
    body = u.world.object_body_ids[0]
    adr = u.model.jnt_qposadr[u.model.body_jntadr[body]]
    u.data.qpos[adr + 3 : adr + 7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]
    mujoco.mj_forward(u.model, u.data)
    assert judge.moved_at_mark(0, "aside") is None  # never marked
    robot.mark("aside")  # the agent's phase mark reaches the judge
    robot.mark("subtask_1")
    moved, tipped = judge.moved_at_mark(0, "subtask_1")
    assert tipped == pytest.approx(90.0, abs=2.0) and moved < 0.1
    assert judge.moved_at_mark(0, "aside") == pytest.approx((moved, tipped))
    # A mark keeps the poses of its first call: a second one, after the target is put back
    # upright and shifted 5 cm, changes nothing.
    u.data.qpos[adr : adr + 7] = [*(u.data.qpos[adr : adr + 3] + [0.05, 0, 0]), 1, 0, 0, 0]
    mujoco.mj_forward(u.model, u.data)
    judge.mark("aside")
    assert judge.moved_at_mark(0, "aside") == pytest.approx((moved, tipped))
    # A mark made now sees the shift and no tip.
    judge.mark("later")
    shifted, upright = judge.moved_at_mark(0, "later")
    assert shifted == pytest.approx(0.05, abs=0.01) and upright < 2.0
