import pytest

from spacedex.config import get_preset, list_presets
from spacedex.errors import ConfigError
from spacedex.perception import PlannerConfig


def test_presets_registered():
    assert {"cpu", "paper", "sim"} <= set(list_presets("planner"))
    paper = get_preset("planner", "paper")
    assert paper.backend == "openai" and paper.confidence_threshold == 0.5
    assert paper.masks.rgbm_size == 518 and paper.masks.segmenter == "sam"
    assert paper.views == ("left", "front", "right")


def test_strict_and_validated():
    with pytest.raises(ConfigError, match="unknown key"):
        PlannerConfig.from_dict({"backnd": "sim"})
    with pytest.raises(ConfigError, match="backend='gpt'"):
        PlannerConfig(backend="gpt")
    with pytest.raises(ConfigError, match="confidence_threshold"):
        PlannerConfig(confidence_threshold=1.5)
    cfg = PlannerConfig().override(**{"masks.segmenter": "sam", "timeout_s": 5})
    assert cfg.masks.segmenter == "sam" and cfg.timeout_s == 5.0
    assert PlannerConfig.from_dict(cfg.to_dict()) == cfg


def test_api_key_never_in_config(monkeypatch):
    monkeypatch.setenv("SPACEDEX_VLM_API_KEY", "sk-secret-123")
    cfg = PlannerConfig(backend="openai")
    assert "sk-secret-123" not in repr(cfg)
    assert "sk-secret-123" not in str(cfg.to_dict())
    assert cfg.to_dict()["openai_api_key_env"] == "SPACEDEX_VLM_API_KEY"
