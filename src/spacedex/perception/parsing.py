"""Turn a VLM's reply text into a ViewAnswer: repair, validate, check the box, scale it back.

Every path out of here is a ViewAnswer. Anything wrong with the reply (no JSON, a missing field,
a box outside the image, a confidence outside [0, 1]) becomes a ``failed`` view with a reason
naming the bad value, so one bad camera never crashes the planner or reads as a silent zero.

Parsing is linear in the reply and bounded: a reply over ``max_chars`` is refused unread, the
fence is found with ``str.find``, strict JSON is tried first, and json-repair (pure Python)
only mends a reply of at most MAX_REPAIR_CHARS whose brackets nest no deeper than an answer's.
The reply is scrubbed of credentials before anything derived from it (reasons, names, ``raw``)
is kept.
"""

from __future__ import annotations

import dataclasses
import json
import re
from typing import Any

import json_repair
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from spacedex.perception.answers import BlockerAnswer, Box, ViewAnswer
from spacedex.perception.config import MAX_REPLY_CHARS
from spacedex.perception.redact import MAX_REASON_CHARS, clip, safe, scrub
from spacedex.perception.scene_truth import RELATIONS

FENCE = "```"
# The prompt's answer nests 4 deep ({ blocked_by: [ { bbox_2d: [ ); far deeper is not an answer.
MAX_NESTING = 32
_BRACKETS = re.compile(r"[\[\]{}]")
_INPUT_CHARS = 120  # of a bad value, quoted in a reason
# json-repair is pure Python (~5 us a character): a longer broken reply is refused, not mended.
MAX_REPAIR_CHARS = 16384


def _relation(value: Any) -> Any:
    # VLMs write "in front of", "on-top-of", "In_Front_Of"; the schema wants one spelling.
    if isinstance(value, str):
        value = re.sub(r"[\s\-]+", "_", value.strip().lower())
    return value


class BlockerReply(BaseModel):
    model_config = ConfigDict(extra="ignore", populate_by_name=True)

    object: str = Field(min_length=1)
    relation: str
    blocks: str | None = None
    bbox_2d: list[float] | None = None

    @field_validator("relation", mode="before")
    @classmethod
    def _norm_relation(cls, v: Any) -> Any:
        v = _relation(v)
        if v not in RELATIONS:
            raise ValueError(f"relation {v!r} is not one of {list(RELATIONS)}")
        return v


class VLMReply(BaseModel):
    """The JSON object the prompt asks for (prompts/planner_user.txt)."""

    model_config = ConfigDict(extra="ignore")

    target: str | None = None
    visible: bool | None = None
    bbox_2d: list[float] | None = None
    confidence: float = Field(ge=0.0, le=1.0)
    layer: int | None = Field(default=None, ge=1, le=3)
    blocked_by: list[BlockerReply] = Field(default_factory=list)
    reason: str | None = None


def _too_deep(text: str) -> bool:
    """Whether brackets nest past MAX_NESTING (strings not told apart: an upper bound)."""
    depth = 0
    for m in _BRACKETS.finditer(text):
        depth = depth + 1 if m.group() in "[{" else max(depth - 1, 0)
        if depth > MAX_NESTING:
            return True
    return False


def extract_json(text: str) -> Any:
    """The JSON value in a reply: inside a ```json fence if any, else from the first brace on.

    json-repair then mends what models commonly break (trailing commas, single quotes, a cut-off
    closing brace, words after the object).
    """
    body = text
    if (i := text.find(FENCE)) >= 0 and (j := text.find(FENCE, i + 3)) >= 0:
        body = text[i + 3 : j]
    starts = [i for i in (body.find("{"), body.find("[")) if i >= 0]
    if not starts:
        raise ValueError("no JSON object in the reply")
    body = body[min(starts) :]
    if _too_deep(body):
        raise ValueError(f"brackets nested more than {MAX_NESTING} deep")
    try:  # well-formed JSON (with words after it) needs no repair
        value, _ = json.JSONDecoder().raw_decode(body)
    except ValueError as e:
        if len(body) > MAX_REPAIR_CHARS:
            raise ValueError(f"not valid JSON ({e}) and too long to repair") from None
        try:
            value = json_repair.loads(body)
        except RecursionError:
            raise ValueError("JSON nested too deeply to repair") from None
    if isinstance(value, list) and len(value) == 1:
        value = value[0]  # Qwen2.5-VL's native grounding format wraps one object in a list
    if not isinstance(value, dict):
        raise ValueError(f"expected one JSON object, got {type(value).__name__}")
    return value


def _check_box(box: list[float] | None, width: int, height: int, what: str) -> tuple[float, ...]:
    if box is None or len(box) != 4:
        raise ValueError(f"{what} {clip(repr(box), _INPUT_CHARS)} must be [x1, y1, x2, y2]")
    x1, y1, x2, y2 = box
    if not (0 <= x1 < x2 <= width and 0 <= y1 < y2 <= height):
        raise ValueError(
            f"{what} {box} is outside the {width}x{height} image sent or empty "
            "(expected 0 <= x1 < x2 <= width, 0 <= y1 < y2 <= height)"
        )
    return tuple(float(v) for v in box)


def _scale(box: tuple[float, ...], sent_wh: tuple[int, int], orig_wh: tuple[int, int]) -> Box:
    sx, sy = orig_wh[0] / sent_wh[0], orig_wh[1] / sent_wh[1]
    x1, y1, x2, y2 = box
    return (x1 * sx, y1 * sy, x2 * sx, y2 * sy)


def _pydantic_reason(e: ValidationError) -> str:
    parts = []
    for err in e.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "reply"
        got = clip(repr(err.get("input")), _INPUT_CHARS)
        parts.append(f"{loc}: {err['msg']} (got {got})")
    return "invalid reply: " + "; ".join(parts)


def parse_reply(
    text: str,
    view: str,
    sent_wh: tuple[int, int],
    orig_wh: tuple[int, int],
    max_chars: int = MAX_REPLY_CHARS,
) -> ViewAnswer:
    """Parse one view's reply. Boxes come in the sent image's pixels and leave in the original's.

    What the answer keeps of the reply (``raw``, reasons, warnings) is scrubbed and cut short.
    """
    if len(text) > max_chars:
        why = (
            f"reply too long: {len(text)} characters, over max_reply_chars={max_chars}; not parsed"
        )
        return ViewAnswer.failed(view, why, raw=safe(text))
    a = _parse(scrub(text), view, sent_wh, orig_wh)
    return dataclasses.replace(
        a,
        raw=clip(a.raw) if a.raw is not None else None,
        reason=clip(a.reason, MAX_REASON_CHARS) if a.reason is not None else None,
        warnings=tuple(clip(w, MAX_REASON_CHARS) for w in a.warnings),
    )


def _parse(text: str, view: str, sent_wh: tuple[int, int], orig_wh: tuple[int, int]) -> ViewAnswer:
    try:
        data = extract_json(text)
    except (ValueError, TypeError) as e:
        return ViewAnswer.failed(view, f"unparseable reply: {e}", raw=text)
    try:
        reply = VLMReply.model_validate(data)
    except ValidationError as e:
        return ViewAnswer.failed(view, _pydantic_reason(e), raw=text)

    if not reply.target:
        why = reply.reason or "the model named no target"
        return ViewAnswer.failed(view, f"no target identified: {why}", raw=text)
    visible = reply.visible if reply.visible is not None else reply.bbox_2d is not None
    if not visible:
        return ViewAnswer(
            view=view,
            status="not_visible",
            target=reply.target,
            confidence=reply.confidence,
            reason=reply.reason or "target not visible in this view",
            raw=text,
        )
    try:
        box = _scale(_check_box(reply.bbox_2d, *sent_wh, what="bbox_2d"), sent_wh, orig_wh)
    except ValueError as e:
        return ViewAnswer.failed(view, str(e), raw=text)

    blockers, warnings = [], []
    for i, b in enumerate(reply.blocked_by):
        bbox = None
        if b.bbox_2d is not None:
            try:
                bbox = _scale(
                    _check_box(b.bbox_2d, *sent_wh, what=f"blocked_by[{i}].bbox_2d"),
                    sent_wh,
                    orig_wh,
                )
            except ValueError as e:
                warnings.append(f"dropped box of blocker {b.object!r}: {e}")
        blocks = None if b.blocks in (None, "", reply.target) else b.blocks
        blockers.append(BlockerAnswer(name=b.object, relation=b.relation, blocks=blocks, box=bbox))
    return ViewAnswer(
        view=view,
        status="ok",
        target=reply.target,
        box=box,
        confidence=reply.confidence,
        layer=reply.layer,
        blockers=tuple(blockers),
        reason=reply.reason,
        warnings=tuple(warnings),
        raw=text,
    )
