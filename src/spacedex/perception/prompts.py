"""Prompt templates live in files (prompts/*.txt) and are filled with ``string.Template``.

``string.Template`` rather than ``str.format`` because the templates spell out JSON, whose braces
would otherwise need escaping. A missing placeholder is an error, never an empty hole.
"""

from __future__ import annotations

import functools
import string
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from spacedex.errors import InputError


@functools.lru_cache(maxsize=32)
def load_template(name: str) -> string.Template:
    """A template from ``spacedex/perception/prompts/`` by file name, or from an absolute path."""
    path = Path(name)
    if path.is_absolute():
        if not path.is_file():
            raise InputError(f"prompt template {name!r} does not exist")
        return string.Template(path.read_text(encoding="utf-8"))
    res = resources.files("spacedex.perception").joinpath("prompts", name)
    if not res.is_file():
        known = sorted(
            p.name for p in resources.files("spacedex.perception").joinpath("prompts").iterdir()
        )
        raise InputError(f"prompt template {name!r} not found; packaged templates: {known}")
    return string.Template(res.read_text(encoding="utf-8"))


def render(name: str, **values: object) -> str:
    try:
        return load_template(name).substitute({k: str(v) for k, v in values.items()})
    except KeyError as e:
        raise InputError(f"prompt template {name!r} needs a value for ${e.args[0]}") from e


def planner_messages(
    system_template: str,
    user_template: str,
    instruction: str,
    width: int,
    height: int,
    object_names: Sequence[str] | None = None,
) -> tuple[str, str]:
    """(system, user) text for one view; ``width``/``height`` are of the image actually sent."""
    hint = render("objects_hint.txt", names=", ".join(object_names)).strip() if object_names else ""
    system = render(system_template).strip()
    user = render(
        user_template,
        instruction=instruction.strip(),
        width=width,
        height=height,
        objects_hint=hint,
    ).strip()
    return system, user
