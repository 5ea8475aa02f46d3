"""What one camera view said about the target: the unit the planner selects among."""

from __future__ import annotations

import dataclasses
from typing import Literal

Box = tuple[float, float, float, float]  # x1, y1, x2, y2 in original-image pixels, x2/y2 exclusive
Status = Literal["ok", "not_visible", "failed"]


@dataclasses.dataclass(frozen=True)
class BlockerAnswer:
    """An object reported in the way: ``name`` blocks ``blocks`` (None = the target itself)."""

    name: str
    relation: str
    blocks: str | None = None
    box: Box | None = None


@dataclasses.dataclass(frozen=True)
class ViewAnswer:
    """A view's parsed reply. ``failed`` views carry a ``reason`` and no confidence (never a 0)."""

    view: str
    status: Status
    target: str | None = None
    box: Box | None = None
    confidence: float | None = None
    layer: int | None = None
    blockers: tuple[BlockerAnswer, ...] = ()
    reason: str | None = None
    warnings: tuple[str, ...] = ()
    raw: str | None = None
    attempts: int = 1
    elapsed_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @classmethod
    def failed(cls, view: str, reason: str, raw: str | None = None) -> ViewAnswer:
        return cls(view=view, status="failed", reason=reason, raw=raw)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["box"] = list(self.box) if self.box else None
        d["blockers"] = [
            {**dataclasses.asdict(b), "box": list(b.box) if b.box else None} for b in self.blockers
        ]
        d["warnings"] = list(self.warnings)
        return d
