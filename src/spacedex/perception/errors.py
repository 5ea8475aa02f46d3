"""Errors the planner raises on purpose (kept beside the planner; could move to spacedex.errors)."""

from __future__ import annotations

from spacedex.errors import SpaceDexError


class PlannerError(SpaceDexError, RuntimeError):
    """A plan cannot be made: a dependency cycle, or a blocker that cannot be located or reached."""


class BackendUnavailable(SpaceDexError, RuntimeError):
    """The VLM back-end is down or unreachable: no model answered, so there is no plan to judge.

    Not a PlannerError, so the agent does not turn it into a failed plan: an outage must stop an
    evaluation (or be recorded as an ``error`` trial), never read as the planner finding no view.
    ``detail`` must already be scrubbed of credentials (``redact.safe``).
    """

    def __init__(self, backend: str, where: str, detail: str) -> None:
        self.backend, self.where, self.detail = backend, where, detail
        super().__init__(f"planner back-end {backend!r} unavailable ({where}): {detail}")

    def __reduce__(self):  # picklable across evaluation worker processes
        return type(self), (self.backend, self.where, self.detail)
