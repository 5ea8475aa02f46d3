"""Match free text ("grab the red soda can", "Red soda-can") to one of the scene's object names.

Used by the sim back-end to ground an instruction, and by the planner to map names a VLM wrote
onto known scene names. A name matches when its last word (the kind: can, box, apple) is in the
text and most of its other words are too; small typos and plurals are tolerated. Two equally
good names are an ambiguity, reported as such rather than guessed.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Sequence

from spacedex.errors import InputError


class NameNotFound(InputError):
    """No scene object, or more than one equally, matches the text."""


def _words(text: str) -> list[str]:
    return [_singular(w) for w in re.findall(r"[a-z0-9]+", text.lower())]


def _singular(w: str) -> str:
    if len(w) > 3 and w.endswith("ies"):
        return w[:-3] + "y"
    if len(w) > 3 and w.endswith("es") and w[-3] in "sxz":
        return w[:-2]
    if len(w) > 2 and w.endswith("s") and not w.endswith("ss"):
        return w[:-1]
    return w


def _word_in(word: str, words: Sequence[str]) -> bool:
    return word in words or any(
        len(word) > 3 and difflib.SequenceMatcher(None, word, w).ratio() >= 0.85 for w in words
    )


def score(text: str, name: str) -> tuple[float, int]:
    """(share of ``name``'s words found in ``text`` + 0.5 if it appears as a phrase, words found).

    (0, 0) when the name's head word is missing: "the can" never means "the cereal box"."""
    words, name_words = _words(text), _words(name)
    if not name_words or not _word_in(name_words[-1], words):
        return (0.0, 0)
    found = sum(_word_in(w, words) for w in name_words)
    phrase = " ".join(name_words) in " ".join(words)
    return (found / len(name_words) + (0.5 if phrase else 0.0), found)


def resolve_name(text: str, names: Sequence[str]) -> str:
    """The one scene name ``text`` refers to; raises NameNotFound naming the candidates.

    A single object of the named kind is taken even if the adjectives differ ("the can" with
    one can); among several, the best-matching one must be a clear winner.
    """
    if text in names:
        return text
    scored = sorted(((score(text, n), n) for n in names), reverse=True)
    candidates = [(s, n) for s, n in scored if s[0] > 0]
    if not candidates:
        raise NameNotFound(f"no object in the scene matches {text!r}; objects: {list(names)}")
    if len(candidates) == 1:
        return candidates[0][1]
    (best, name), (second, _) = candidates[0], candidates[1]
    if best[0] < 0.5 or best == second:
        tied = (
            [n for s, n in candidates if s == best]
            if best == second
            else [n for _, n in candidates]
        )
        raise NameNotFound(f"{text!r} is ambiguous: it could mean any of {tied}")
    return name
