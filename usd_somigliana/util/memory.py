"""The process and the system's memory: freed heap handed back, and what is still free.

Many small arrays freed one after another (the leaves of a compressed binding as they move
into a layer's arrays) leave their pages in the C allocator's free lists: the process keeps
them, so its peak memory counts the binding twice. glibc's ``malloc_trim`` returns the free
pages, wherever they are in the heap; elsewhere this does nothing. :func:`free_memory` says
how much more the system can give (what a bind's estimate is compared with).
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["free_memory", "release_free_memory"]

#: Where Linux says how much memory can be had without swapping.
MEMINFO = "/proc/meminfo"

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


def free_memory() -> int | None:
    """Bytes the system can still give without swapping: ``MemAvailable`` of
    ``/proc/meminfo`` (the free memory plus the caches the kernel can drop; Linux 3.14 and
    later). None where that is not known (another system, or a kernel without it)."""
    try:
        with open(MEMINFO, encoding="ascii") as lines:
            for line in lines:
                name, _, value = line.partition(":")
                if name == "MemAvailable":
                    number, *unit = value.split()
                    return int(number) * (1024 if unit == ["kB"] else 1)
    except (OSError, ValueError):
        return None
    return None
