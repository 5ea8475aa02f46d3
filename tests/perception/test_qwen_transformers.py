"""The in-process Qwen2.5-VL back-end on a tiny random model of the real class."""

import numpy as np
import pytest
from perception_tiny_models import tiny_qwen

from spacedex.errors import InputError
from spacedex.perception import PlannerConfig, TierAwarePlanner
from spacedex.perception.backends.qwen_transformers import QwenVLTransformersVLM


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny-qwen")
    tiny_qwen(d)
    return d


def test_loads_from_directory_and_generates(checkpoint):
    cfg = PlannerConfig(
        backend="transformers",
        transformers_model=str(checkpoint),
        send_long_side=56,
        min_send_side=28,
        max_new_tokens=16,
    )
    backend = QwenVLTransformersVLM.from_pretrained(cfg)
    image = np.random.default_rng(0).integers(0, 255, (30, 50, 3), dtype=np.uint8)
    reply = backend.complete("front", image, "grab the red can", None)
    assert isinstance(reply.text, str)
    # The model saw a 56 x 28 image (long side 56, multiples of 28): its bbox frame.
    assert reply.sent_wh == (56, 28)
    # A random model writes no valid JSON: that is a failed view with a reason, not a crash.
    answer = backend.query("front", image, "grab the red can")
    assert answer.status in ("failed", "ok", "not_visible") and (answer.ok or answer.reason)


def test_through_the_planner(checkpoint):
    cfg = PlannerConfig(
        backend="transformers",
        transformers_model=str(checkpoint),
        send_long_side=56,
        min_send_side=28,
        max_new_tokens=16,
    )
    images = {v: np.full((28, 28, 3), 128, np.uint8) for v in cfg.views}
    res = TierAwarePlanner(cfg).plan("grab the red can", images)
    assert set(res.answers) == set(cfg.views)


def test_missing_checkpoint_is_clear_error(tmp_path):
    cfg = PlannerConfig(backend="transformers", transformers_model=str(tmp_path / "nope"))
    with pytest.raises(InputError, match="is not a directory"):
        QwenVLTransformersVLM.from_pretrained(cfg)
    cfg = PlannerConfig(backend="transformers", transformers_model="nobody/not-a-cached-model")
    with pytest.raises(InputError, match="neither a local directory nor in the Hugging Face cache"):
        QwenVLTransformersVLM.from_pretrained(cfg)
