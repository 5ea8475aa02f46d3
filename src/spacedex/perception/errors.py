"""Errors the planner raises on purpose (kept beside the planner; could move to spacedex.errors)."""

from __future__ import annotations

from spacedex.errors import SpaceDexError


class PlannerError(SpaceDexError, RuntimeError):
    """A plan cannot be made: a dependency cycle, or a blocker that cannot be located or reached."""
