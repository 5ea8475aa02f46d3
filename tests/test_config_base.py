"""Config base: strict (de)serialisation, validation with named values, presets."""

import pytest

from spacedex.config import get_preset, list_presets, parse_overrides
from spacedex.errors import ConfigError
from spacedex.sim.config import SimConfig


def test_round_trip_and_override():
    cfg = SimConfig(image_size=64)
    assert SimConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.override(image_size=96).image_size == 96
    assert cfg.image_size == 64  # frozen: override returns a copy


def test_unknown_key_lists_valid_keys():
    with pytest.raises(ConfigError, match="valid keys: .*image_size"):
        SimConfig.from_dict({"image_sise": 64})


def test_validation_names_the_bad_value():
    with pytest.raises(ConfigError, match="physics_dt=0.01"):
        SimConfig(physics_dt=0.01)
    with pytest.raises(ConfigError, match="control_hz=33"):
        SimConfig(control_hz=33.0)
    with pytest.raises(ConfigError, match="integrator='rk5'"):
        SimConfig(integrator="rk5")
    with pytest.raises(ConfigError, match="image_size"):
        SimConfig.from_dict({"image_size": "big"})


def test_optional_fields_are_checked_as_their_type_or_none():
    import dataclasses

    from spacedex.config import Config

    @dataclasses.dataclass(frozen=True)
    class Opt(Config):
        depth: float | None = None

    assert Opt().override(depth=1).depth == 1.0 and isinstance(Opt().override(depth=1).depth, float)
    assert Opt(depth=0.5).override(depth=None).depth is None
    with pytest.raises(ConfigError, match="Opt.depth='deep' has type str; expected float or None"):
        Opt().override(depth="deep")


def test_presets():
    assert get_preset("sim", "paper").image_size == 518
    assert get_preset("sim", "cpu").image_size == 128
    assert {"cpu", "paper"} <= set(list_presets("sim"))
    with pytest.raises(ConfigError, match="unknown sim preset 'gpu'"):
        get_preset("sim", "gpu")
    with pytest.raises(ConfigError, match="unknown config kind"):
        get_preset("robot", "cpu")


def test_parse_overrides_reads_json_values():
    assert parse_overrides(["a=3", "b=true", "c=hello", "d=[1,2]"]) == {
        "a": 3,
        "b": True,
        "c": "hello",
        "d": [1, 2],
    }
    with pytest.raises(ConfigError, match="key=value"):
        parse_overrides(["oops"])


def test_pinned_settings_refuse_a_changed_value_and_default_a_new_key(tmp_path):
    import json

    from spacedex.errors import InputError
    from spacedex.io import pin_settings

    path = tmp_path / "job.json"
    pin_settings(path, {"size": 128})  # first run: written
    pin_settings(path, {"size": 128, "noise": 0.0}, defaults={"noise": 0.0})  # added later
    assert json.loads(path.read_text()) == {"size": 128}
    with pytest.raises(InputError, match=r"noise: 0.0 stored, 0.1 asked"):
        pin_settings(path, {"size": 128, "noise": 0.1}, defaults={"noise": 0.0})
    with pytest.raises(InputError, match=r"noise: None stored"):
        pin_settings(path, {"size": 128, "noise": 0.0})  # no default: a new key is a change
