"""The SpaceDex agent: plan once, then run each sub-task with a receding-horizon controller and
local recovery (paper Sec. III-A and III-D).

    robot = SimRobot(env)      # spacedex.evaluation.sim_robot; or any RobotInterface (a real robot)
    robot.reset(seed=3, options={"split": "unseen"})
    agent = SpaceDexAgent(policy)                  # anything with predict_chunk(obs)
    result = agent.run(robot, seed=3, oracles=robot.oracles(agent.cfg.oracles))

Flow. The tier-aware planner is asked once (all head views in parallel) and returns ordered
sub-tasks: blockers first (``remove``), the target last (``grasp``). Every sub-task's object is
segmented from the plan's box in its view on the planning frame and tracked every frame from
then on (so a target nudged while its blocker is removed keeps its mask); the policy sees that view's mask (the other views' masks are zero) and ``view`` = its
index. Receding horizon: predict a chunk of H_a actions, execute the first ``n_action_steps``,
observe, predict again.

A removal ends when the agent senses the blocker lifted and held (``RemovalDetector``: a
multi-finger hold on the fingertips with the grasp site risen by ``removal_lift_m`` for
``removal_hold_steps`` steps). The agent then *places it aside* with a scripted motion, not the
policy: pull the hand straight back out of the shelf at the same height, then move it in a
straight line to a release point beside the shelf (stepwise arm IK on the robot's kinematic
model with the shelf it knows: ``shelf_description``), open the hand (the object drops to the
floor outside the shelf), and return to the home arm posture. The target's grasp then starts
from there.

Local recovery, without re-planning, at most ``max_regrasps`` / ``max_backoffs`` times per
sub-task, each one logged in the result:

* slip (``SlipDetector``): the reduced fingertip forces showed a hold (at least
  ``hold_min_fingers`` fingers above ``contact_force_n`` for ``hold_min_steps`` steps), and then
  the total force collapsed below ``slip_drop_ratio`` of its peak during that hold -> re-grasp:
  open the hand with the arm still, then let the policy close it again with a fresh chunk;
* shelf collision (``EffortCollisionDetector``): the arm's joint efforts departed from what
  the commanded motion needs -> back off: replay the arm's last ``backoff_steps`` joint
  positions in reverse (a path known to be free), then predict a fresh chunk with new sampling
  noise.

The privilege boundary. Everything the agent and its parts use at run time is what a real
robot provides: the ``RobotInterface`` (camera images, joint positions and efforts, tactile,
the instruction) and a shelf description a user measures once. The simulator's truth is the
evaluator's; the agent may borrow a part of it only as a named oracle
(``AgentConfig.oracles``, ``spacedex.agent.oracles``), and every result says which it used.
"""

from spacedex.agent.config import (
    PLACE_ASIDE_MARK,
    REMOVED,
    AgentConfig,
    takes_seed,
    with_policy_oracle,
)
from spacedex.agent.core import SpaceDexAgent
from spacedex.agent.oracles import DEFAULT_ORACLES, ORACLES, Oracles, PrivilegeError
from spacedex.agent.results import AgentResult, Recovery, SubTaskResult
from spacedex.scripted_paths import N_ARM

__all__ = [
    "DEFAULT_ORACLES",
    "N_ARM",
    "ORACLES",
    "PLACE_ASIDE_MARK",
    "REMOVED",
    "AgentConfig",
    "AgentResult",
    "Oracles",
    "PrivilegeError",
    "Recovery",
    "SpaceDexAgent",
    "SubTaskResult",
    "takes_seed",
    "with_policy_oracle",
]
