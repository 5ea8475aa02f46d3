"""The paper's view-selection rule: v* = argmax_v c^v subject to c^{v*} > threshold."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from spacedex.perception.answers import ViewAnswer


def select_view(
    answers: Mapping[str, ViewAnswer], threshold: float, order: Sequence[str] | None = None
) -> str | None:
    """The most confident successful view strictly above ``threshold``, or None.

    Failed and not-visible views never win, whatever confidence they carry. Ties go to the view
    listed first in ``order`` (the config's view order), so the choice is deterministic.
    """
    order = list(order) if order is not None else list(answers)
    best: str | None = None
    for view in order:
        a = answers.get(view)
        if a is None or not a.ok or a.confidence is None or a.box is None:
            continue
        if a.confidence > threshold and (best is None or a.confidence > answers[best].confidence):
            best = view
    return best


def describe(answers: Mapping[str, ViewAnswer]) -> str:
    """One line per view for error messages: "left 0.31, front failed (timeout: ...)"."""
    parts = []
    for v, a in answers.items():
        if a.status == "failed":
            parts.append(f"{v} failed ({a.reason})")
        elif a.status == "not_visible":
            parts.append(f"{v} not visible")
        else:
            parts.append(f"{v} {a.confidence:.2f}")
    return ", ".join(parts)
