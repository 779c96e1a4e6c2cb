"""The process and the system's memory: large arrays mapped in, freed heap handed back, and
what is still free.

A new large array gets its pages one fault at a time as it is first written: measured on a
2-core virtual machine, first writes of 663 MiB took 0.8-1.9 s, as long as the bind that
fills them, where the same writes into mapped-in pages took 0.03 s and the mapping 0.28 s.
:func:`populated_empty` maps large arrays in with ``MAP_POPULATE`` (Linux), so the kernel
fills the page tables in one pass.

Many small arrays freed one after another (the leaves of a compressed binding as they move
into a layer's arrays) leave their pages in the C allocator's free lists: the process keeps
them, so its peak memory counts the binding twice. glibc's ``malloc_trim`` returns the free
pages, wherever they are in the heap; elsewhere this does nothing. :func:`free_memory` says
how much more the system can give (what a bind's estimate is compared with).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import mmap

import numpy as np

__all__ = ["POPULATE_BYTES", "free_memory", "populated_empty", "release_free_memory"]

#: Arrays from this size up are mapped in by :func:`populated_empty` (smaller ones come from
#: the allocator, whose pages are often in use already).
POPULATE_BYTES = 64 * 2 ** 20


def populated_empty(shape, dtype=np.float64) -> np.ndarray:
    """``np.empty(shape, dtype)``, C-contiguous, with its pages mapped in up front when it
    is large (:data:`POPULATE_BYTES`) and the system has ``MAP_POPULATE`` (Linux): an
    anonymous private mapping the array owns, returned to the system when the array and its
    views are gone. Elsewhere, or if the mapping fails, plain ``np.empty``."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape, dtype=np.int64))
    nbytes = count * dtype.itemsize
    populate = getattr(mmap, "MAP_POPULATE", 0)
    if nbytes < POPULATE_BYTES or not populate:
        return np.empty(shape, dtype=dtype)
    try:
        mapped = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | populate)
    except (OSError, ValueError):
        return np.empty(shape, dtype=dtype)
    return np.frombuffer(mapped, dtype=dtype, count=count).reshape(shape)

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
