"""Scrub credentials from text before it is stored: replies, error messages, reasons, tracebacks.

A planner server's reply (or its error body) is written to plan.json and trial records. A proxy
that echoes the request's ``Authorization`` header would put the API key there, so every reply
and error text passes through ``scrub`` before it is parsed or stored, and ``safe`` also cuts it
to a few KB. Every pattern is linear in the text (possessive quantifiers, bounded windows), so a
hostile multi-megabyte reply cannot stall the thread that scrubs it.
"""

from __future__ import annotations

import os
import re

REDACTED = "<redacted>"  # no bracket: a scrubbed reply must still parse
MAX_STORED_CHARS = 4096  # raw replies and tracebacks kept for diagnosis
MAX_REASON_CHARS = 1000  # one reason or error line
_MIN_SECRET_LEN = 6  # shorter env values would match ordinary words

# Environment variables whose values are secrets (back-ends add theirs, e.g. openai_api_key_env).
_SECRET_ENVS: set[str] = {"SPACEDEX_VLM_API_KEY", "OPENAI_API_KEY", "HF_TOKEN"}

_KEYS = (
    r"(?:proxy-)?authorization|x-api-key|api[_-]?key|apikey|access[_-]?token|auth[_-]?token"
    r"|refresh[_-]?token|id[_-]?token|token|client[_-]?secret|secret|password|passwd"
)
# key [quote] (: or =) [scheme] value; the value is a quoted string or one bare word.
_KEY_VALUE = re.compile(
    rf"(?i)(?<![A-Za-z0-9_-])({_KEYS})(?![A-Za-z0-9_-])(\"?'?\s*+[:=]\s*+)"
    r"(?:(?:bearer|basic|token)\s++)?"
    r"(\"[^\"]{0,1024}+\"?|'[^']{0,1024}+'?|[^\s\"',;&}\]]{1,1024}+)"
)
_BEARER = re.compile(r"(?i)\b(bearer|basic)\s++[A-Za-z0-9._~+/=-]{4,}+")
_TOKENS = re.compile(
    r"(?<![A-Za-z0-9])(?:"
    r"(?:sk|rk|pk)-[A-Za-z0-9_-]{16,}+"  # OpenAI-style keys
    r"|hf_[A-Za-z0-9]{20,}+|gh[pousr]_[A-Za-z0-9]{20,}+|xox[abpr]-[A-Za-z0-9-]{10,}+"
    r"|AKIA[0-9A-Z]{16}"
    r"|eyJ[A-Za-z0-9_-]{8,}+\.[A-Za-z0-9_-]{8,}+\.[A-Za-z0-9_-]{8,}+"  # JWT
    r")"
)
# Long random-looking tokens shortly after a word that says "credential".
_CONTEXT = re.compile(r"(?i)auth|bearer|token|secret|key|credential|password")
_LONG_TOKEN = re.compile(r"[A-Za-z0-9+/=_-]{24,}+")
_CONTEXT_WINDOW = 40


def register_secret_env(name: str) -> None:
    """Also scrub the value of environment variable ``name`` wherever it appears."""
    if name:
        _SECRET_ENVS.add(name)


def _secret_values() -> list[str]:
    values = {os.environ.get(n, "") for n in _SECRET_ENVS}
    # Longest first, so a key that contains another is removed whole.
    return sorted((v for v in values if len(v) >= _MIN_SECRET_LEN), key=len, reverse=True)


def _key_value(m: re.Match) -> str:
    value = m.group(3)
    quote = value[0] if value[0] in "\"'" else ""
    return f"{m.group(1)}{m.group(2)}{quote}{REDACTED}{quote}"


def _random_looking(token: str) -> bool:
    return any(c.isdigit() for c in token) and any(c.isalpha() for c in token)


def _context_tokens(text: str) -> str:
    out, pos, last = [], 0, 0
    while (m := _CONTEXT.search(text, pos)) is not None:
        t = _LONG_TOKEN.search(text, m.end(), min(len(text), m.end() + _CONTEXT_WINDOW))
        pos = m.end()
        if t is None:
            continue
        full = _LONG_TOKEN.match(text, t.start())  # the whole token, past the window
        assert full is not None
        if _random_looking(full.group()):
            out += [text[last : full.start()], REDACTED]
            last = full.end()
        pos = max(pos, full.end())  # never rescan a token: keeps this linear
    return "".join(out) + text[last:] if out else text


def scrub(text: str, secrets: tuple[str, ...] = ()) -> str:
    """``text`` with every credential-looking part replaced by ``<redacted>``."""
    if not text:
        return text
    for value in (*sorted(secrets, key=len, reverse=True), *_secret_values()):
        if value and len(value) >= _MIN_SECRET_LEN:
            text = text.replace(value, REDACTED)
    text = _KEY_VALUE.sub(_key_value, text)
    text = _BEARER.sub(lambda m: f"{m.group(1)} {REDACTED}", text)
    text = _TOKENS.sub(REDACTED, text)
    return _context_tokens(text)


def clip(text: str, limit: int = MAX_STORED_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how much was cut."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... [{len(text) - limit} more characters cut]"


def safe(text: str | None, limit: int = MAX_STORED_CHARS) -> str | None:
    """Scrubbed and cut to ``limit``: the form in which reply or error text may be stored."""
    if text is None:
        return None
    text = str(text)
    # Scrub a little past the cut, so a key straddling it is removed whole, then cut.
    head = scrub(text[: limit + 512])
    if len(text) <= limit + 512 and len(head) <= limit:
        return head
    return f"{head[:limit]}... [{max(len(text) - limit, 1)} more characters cut]"
