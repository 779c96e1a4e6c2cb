"""Words for messages and reports: counts with their nouns, lists joined with "and"."""

from __future__ import annotations

__all__ = ["join_words", "plural"]


def plural(n: int, noun: str) -> str:
    """``"1 frame"``, ``"3 frames"``, ``"2 properties"``: a count with its noun.

    Only the last word of ``noun`` is inflected (``"time sample"`` -> ``"time samples"``);
    a final consonant-y becomes -ies.
    """
    if n == 1:
        return f"1 {noun}"
    if noun.endswith("y") and noun[-2:-1] not in ("a", "e", "i", "o", "u"):
        return f"{n} {noun[:-1]}ies"
    return f"{n} {noun}s"


def join_words(words) -> str:
    """``"a"``, ``"a and b"``, ``"a, b and c"``."""
    words = [str(w) for w in words]
    if len(words) <= 1:
        return "".join(words)
    return f"{', '.join(words[:-1])} and {words[-1]}"
