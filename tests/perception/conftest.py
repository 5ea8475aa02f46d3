"""Fixtures for the planner tests."""

import pytest
from perception_scenes import build_scene

from spacedex.perception import SceneTruth


@pytest.fixture
def scene() -> SceneTruth:
    return build_scene()
