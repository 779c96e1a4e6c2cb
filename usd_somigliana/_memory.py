"""Handing freed heap memory back to the operating system.

Many small arrays freed one after another (the leaves of a compressed binding as they move
into a layer's arrays) leave their pages in the C allocator's free lists: the process keeps
them, so its peak memory counts the binding twice. glibc's ``malloc_trim`` returns the free
pages, wherever they are in the heap; elsewhere this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["release_free_memory"]

_TRIM: list = []


def release_free_memory() -> None:
    """Return the allocator's free pages to the system (glibc only; otherwise nothing)."""
    if not _TRIM:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _TRIM.append(libc.malloc_trim)
        except (OSError, AttributeError):
            _TRIM.append(None)
    if _TRIM[0] is not None:
        _TRIM[0](0)
