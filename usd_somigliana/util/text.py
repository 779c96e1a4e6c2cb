"""Words for messages and reports: counts with their nouns, lists joined with "and", and
sizes (one formatter, so that every note, help text and ``info`` line says the same)."""

from __future__ import annotations

__all__ = ["join_words", "plural", "ratio_text", "seconds_text", "size_text"]

#: Bytes in a MiB: every size the package prints is in MiB (2**20 bytes).
MIB = 2 ** 20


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


def seconds_text(seconds: float) -> str:
    """A duration as notes print it: "21 s", "1,234 s", "2.5 s", "0.0031 s"."""
    return f"{seconds:,.0f} s" if seconds >= 10 else f"{seconds:.2g} s"


def size_text(nbytes: float) -> str:
    """``"77.3 MiB"``, ``"12,345.6 MiB"``, ``"0.041 MiB"``: a byte count in MiB."""
    mib = float(nbytes) / MIB
    return f"{mib:,.1f} MiB" if mib >= 0.1 or mib == 0 else f"{mib:.2g} MiB"


def ratio_text(dense_bytes: float, stored_bytes: float) -> str:
    """``"2.1x smaller"``: how many times smaller stored is than dense (one decimal)."""
    ratio = float(dense_bytes) / stored_bytes if stored_bytes else float("inf")
    return f"{ratio:.1f}x smaller"
