"""Low-level controller: DiT diffusion policy with wrist-centric attention and arm-hand heads."""

from spacedex.policy.config import ABLATIONS, PolicyConfig, cpu_config, paper_config
from spacedex.policy.factory import load_policy, make_policy
from spacedex.policy.inputs import prepare_observation
from spacedex.policy.policy import SpaceDexPolicy

__all__ = [
    "ABLATIONS",
    "PolicyConfig",
    "SpaceDexPolicy",
    "cpu_config",
    "load_policy",
    "make_policy",
    "paper_config",
    "prepare_observation",
]
