import pytest
from policy_helpers import make_tiny_policy

from spacedex.policy import SpaceDexPolicy


@pytest.fixture
def tiny_policy() -> SpaceDexPolicy:
    return make_tiny_policy()
