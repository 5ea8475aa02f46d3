"""MuJoCo tiered-shelf world: robot, shelf, objects, cameras, tactile and the Gymnasium env."""

import gymnasium as gym

ENV_ID = "SpaceDex/TieredShelfGrasp-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="spacedex.sim.env:TieredShelfGraspEnv")
