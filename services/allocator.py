"""glibc's allocator set up for a long-running service that must give memory back.

A refused oversized payload (tests/faults/test_crafted.py: three of 50 MB) is received by
the transport's threads into 64 KiB buffers. With glibc's defaults each of those threads
allocates from its own arena, a heap of its own, and what such a heap holds after the
buffers are freed is not reliably returned: in 2 of 18 runs on a fresh venv the
segmenter's RSS stayed 6–13 % above its level before (one 64 MiB-aligned thread heap
10–26 MiB resident; 4 of 4 CI runs, +7 to +18 %), whatever ``malloc_trim`` and a fixed trim
threshold did. With a single arena (``M_ARENA_MAX`` = 1) every thread allocates from the
main heap, which ``malloc_trim`` trims in full: 14 of 14 runs came back to 0.996–0.998 of
before.

``configure`` therefore sets, through ``mallopt``: one arena, and the mmap threshold fixed at
1 MiB (glibc otherwise raises it to the largest mapped block freed, up to 32 MiB, and a big
buffer then comes from the heap). It must run before any thread allocates (an arena is bound
to a thread at its first allocation), so the package's ``__init__`` calls it before anything
imports numpy, whose BLAS starts threads at import. Without glibc it does nothing.
"""

from __future__ import annotations

import ctypes

#: glibc's ``mallopt`` parameters (malloc.h).
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8
#: The mmap threshold set (bytes).
THRESHOLD_BYTES = 1 << 20


def _libc() -> ctypes.CDLL | None:
    """glibc, or None where it is not the C library."""
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:
        return None


def configure() -> bool:
    """One malloc arena and the mmap threshold at 1 MiB; True when glibc took both."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mallopt"):
        return False
    settings = ((_M_ARENA_MAX, 1), (_M_MMAP_THRESHOLD, THRESHOLD_BYTES))
    return all(bool(libc.mallopt(p, v)) for p, v in settings)


def trim() -> bool:
    """Give free heap memory back to the OS (glibc ``malloc_trim``); False where
    unavailable or when nothing was released."""
    libc = _libc()
    if libc is None or not hasattr(libc, "malloc_trim"):
        return False
    return bool(libc.malloc_trim(0))
