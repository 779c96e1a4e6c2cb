"""The process and the system's memory: large arrays mapped in, freed heap handed back, and
what is still free.

A new large array gets its pages one fault at a time as it is first written: measured on a
2-core virtual machine, first writes of 663 MiB took 0.8-1.9 s, as long as the bind that
fills them, where the same writes into mapped-in pages took 0.03 s and the mapping 0.28 s.
:func:`populated_empty` maps large arrays in before they are written (Linux): chunk by
chunk in transparent huge pages, 2 MiB each, which map in about 8x faster than 4 KiB ones
(331 MiB: 0.015-0.025 s against 0.11-0.15 s), as long as they come at least as quickly
as small pages would; the system may stop to compact memory for them (measured once
0.9 s for 331 MiB, 7 s for 2 GiB), so from the first chunk that comes slower, small pages.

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

#: :func:`populated_empty` maps its pages in chunks of this many bytes (a multiple of the
#: 2 MiB huge page), timing each.
POPULATE_CHUNK = 32 * 2 ** 20

#: Seconds per byte small (4 KiB) pages take to map in (measured 0.11-0.15 s for 331 MiB on
#: a 2-core virtual machine): a chunk of huge pages that takes longer ends their use.
SMALL_PAGE_SECONDS = 4e-10

#: ``madvise`` advice that maps pages in for writing (Linux 5.14), not in every Python's
#: mmap module.
MADV_POPULATE_WRITE = getattr(mmap, "MADV_POPULATE_WRITE", 23)


def populated_empty(shape, dtype=np.float64) -> np.ndarray:
    """``np.empty(shape, dtype)``, C-contiguous, with its pages mapped in up front when it
    is large (:data:`POPULATE_BYTES`) on Linux: an anonymous private mapping the array owns,
    returned to the system when the array and its views are gone, mapped in huge pages while
    they come quickly (see the module's notes). Elsewhere, or if the mapping fails, plain
    ``np.empty``."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape, dtype=np.int64))
    nbytes = count * dtype.itemsize
    if nbytes < POPULATE_BYTES or not getattr(mmap, "MAP_POPULATE", 0):
        return np.empty(shape, dtype=dtype)
    try:
        mapped = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    except (OSError, ValueError):
        return np.empty(shape, dtype=dtype)
    _map_in(mapped, nbytes)
    return np.frombuffer(mapped, dtype=dtype, count=count).reshape(shape)


def _map_in(mapped: mmap.mmap, nbytes: int) -> None:
    """Map in a fresh mapping's pages chunk by chunk, in huge pages until a chunk of them
    comes slower than small pages would."""
    import time

    huge = hasattr(mmap, "MADV_HUGEPAGE")
    pages = np.frombuffer(mapped, dtype=np.uint8)
    for start in range(0, nbytes, POPULATE_CHUNK):
        length = min(POPULATE_CHUNK, nbytes - start)
        began = time.perf_counter()
        try:
            if huge:
                mapped.madvise(mmap.MADV_HUGEPAGE, start, length)
            mapped.madvise(MADV_POPULATE_WRITE, start, length)
        except OSError:                     # older kernels: one write per page
            pages[start:start + length:mmap.PAGESIZE] = 0
        if huge and time.perf_counter() - began > SMALL_PAGE_SECONDS * length:
            huge = False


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
