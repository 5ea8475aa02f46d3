"""Typed, self-validating configs and named presets.

Every config is a frozen dataclass that validates itself in ``__post_init__``. ``from_dict`` is
strict: an unknown key is an error that lists the valid ones, so a typo never silently falls
back to a default. Sub-packages define their own config classes on the same base and register
presets here through :func:`register_preset`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from spacedex.errors import ConfigError

C = TypeVar("C", bound="Config")


def check(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def check_choice(name: str, value: Any, choices: Iterable[Any]) -> None:
    choices = list(choices)
    if value not in choices:
        raise ConfigError(f"{name}={value!r} is not valid; expected one of {choices}")


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None) -> None:
    if lo is not None and not value >= lo:
        raise ConfigError(f"{name}={value!r} must be >= {lo}")
    if hi is not None and not value <= hi:
        raise ConfigError(f"{name}={value!r} must be <= {hi}")


@dataclasses.dataclass(frozen=True)
class Config:
    """Base for every SpaceDex config: strict (de)serialisation and dotted overrides."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:  # overridden by subclasses
        return None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Config):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        if not isinstance(data, dict):
            raise ConfigError(f"{cls.__name__} expects a mapping, got {type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ConfigError(
                f"unknown key(s) {unknown} for {cls.__name__}; valid keys: {sorted(fields)}"
            )
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for name, value in data.items():
            kwargs[name] = _coerce(hints[name], value, f"{cls.__name__}.{name}")
        return cls(**kwargs)

    def override(self: C, **dotted: Any) -> C:
        """Return a copy with ``a.b=value`` style overrides applied (validated again)."""
        data = self.to_dict()
        for key, value in dotted.items():
            parts = key.split(".")
            node = data
            for p in parts[:-1]:
                if p not in node or not isinstance(node[p], dict):
                    raise ConfigError(f"override {key!r}: {p!r} is not a config section")
                node = node[p]
            if parts[-1] not in node:
                raise ConfigError(
                    f"override {key!r}: unknown key {parts[-1]!r}; valid keys: {sorted(node)}"
                )
            node[parts[-1]] = value
        return type(self).from_dict(data)


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and issubclass(tp, Config):
        return value if isinstance(value, tp) else tp.from_dict(value)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, where) for v in value)
        return tuple(_coerce(a, v, where) for a, v in zip(args, value, strict=False))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        if len(args) == 1:  # ``X | None``: checked as X, named as optional
            try:
                return _coerce(args[0], value, where)
            except ConfigError as e:
                raise ConfigError(f"{e} or None") from None
        return value  # wider unions are left to the config's own validate()
    if tp in (int, float) and isinstance(value, bool):  # bool is an int subclass
        raise ConfigError(f"{where}={value!r} has type bool; expected {tp.__name__}")
    if tp is float and isinstance(value, int):
        return float(value)
    if tp is float and isinstance(value, float) and math.isnan(value):
        raise ConfigError(f"{where}=nan; expected a number")
    if tp in (int, float, str, bool) and not isinstance(value, tp):
        raise ConfigError(
            f"{where}={value!r} has type {type(value).__name__}; expected {tp.__name__}"
        )
    return value


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """Parse ``key=value`` CLI overrides; values are read as JSON when they parse as JSON."""
    import json

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


# -- named presets ---------------------------------------------------------------------------

_PRESETS: dict[str, dict[str, Callable[[], Config]]] = {}


def register_preset(kind: str, name: str, factory: Callable[[], Config]) -> None:
    _PRESETS.setdefault(kind, {})[name] = factory


# Where each kind's presets are registered; imported on first use so that asking for a sim
# preset does not import torch.
_PRESET_MODULES = {
    "sim": "spacedex.sim.config",
    "policy": "spacedex.policy.config",
    "planner": "spacedex.perception.config",
}


def get_preset(kind: str, name: str) -> Config:
    _load_presets(kind)
    if kind not in _PRESETS:
        raise ConfigError(
            f"unknown config kind {kind!r}; expected one of {sorted(_PRESET_MODULES)}"
        )
    table = _PRESETS[kind]
    if name not in table:
        raise ConfigError(f"unknown {kind} preset {name!r}; expected one of {sorted(table)}")
    return table[name]()


def list_presets(kind: str) -> list[str]:
    _load_presets(kind)
    return sorted(_PRESETS.get(kind, {}))


def _load_presets(kind: str) -> None:
    import importlib

    if kind in _PRESET_MODULES and kind not in _PRESETS:
        importlib.import_module(_PRESET_MODULES[kind])
