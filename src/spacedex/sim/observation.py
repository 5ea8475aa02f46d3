"""An observation whose camera images are rendered when first read.

Rendering the four cameras, their segmentation and depth is about 40 % of an evaluation's
control step on a CPU, while the agent reads images only when it asks the policy for a chunk
(every 16 steps) and the sim tracker reads them only when its mask is needed. The cheap keys
(tactile, proprio, ...) are filled at once, so the sensor-noise stream and everything computed
from the state are those of an eager observation; an image key is rendered on first read, from
the physics as it was when the observation was made.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

from spacedex.errors import InputError

# One render fills one or more keys (a segmentation render gives head_seg and head_mask).
Render = Callable[[], dict[str, Any]]


class LazyObservation(Mapping[str, Any]):
    """Read-only mapping of observation keys; ``renders`` maps each deferred key to its render.

    ``is_current()`` says whether the simulator is still at the state the observation was made
    in; reading a deferred key that was never rendered once it is not raises, since rendering
    then would show a later state than the observation's.
    """

    def __init__(
        self, values: dict[str, Any], renders: dict[str, Render], is_current: Callable[[], bool]
    ) -> None:
        self._values = dict(values)
        self._renders = {k: r for k, r in renders.items() if k not in self._values}
        self._keys = (*self._values, *self._renders)
        self._is_current = is_current

    def __getitem__(self, key: str) -> Any:
        if key in self._values:
            return self._values[key]
        render = self._renders.get(key)
        if render is None:
            raise KeyError(key)
        if not self._is_current():
            raise InputError(
                f"observation key {key!r} was first read after the simulator moved on; read "
                "images before the next step, or make the env with lazy_images=False"
            )
        for k, v in render().items():
            self._values[k] = v
            self._renders.pop(k, None)
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: object) -> bool:
        return key in self._values or key in self._renders

    @property
    def rendered(self) -> tuple[str, ...]:
        """The keys that hold values now (eager ones and deferred ones already read)."""
        return tuple(self._values)

    def to_dict(self) -> dict[str, Any]:
        """Every key, rendering what was not yet (while the observation is current)."""
        return {k: self[k] for k in self._keys}
