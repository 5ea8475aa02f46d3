import pytest
from policy_helpers import make_tiny_policy

from spacedex.expert import collect as C
from spacedex.policy import SpaceDexPolicy
from spacedex.sim.config import SimConfig
from spacedex.sim.env import TieredShelfGraspEnv


@pytest.fixture
def tiny_policy() -> SpaceDexPolicy:
    return make_tiny_policy()


@pytest.fixture(scope="module")
def env():
    """A 32 px simulator without depth images, for scene rebuilds and short rollouts."""
    e = TieredShelfGraspEnv(SimConfig(image_size=32, render_depth=False))
    yield e
    e.close()


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two short expert attempts at 32 px (kept although they do not finish: 15 steps)."""
    out = tmp_path_factory.mktemp("demos") / "demos"
    C.collect(
        C.CollectConfig(
            out=out, episodes=2, resolution=32, max_steps=15, keep_failures=True,
            recovery_fraction=0.0,
        ),
        progress=False,
    )  # fmt: skip
    return out
