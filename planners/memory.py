"""Keep freed heap memory for reuse, so that large numpy temporaries do not page-fault.

A planning cycle allocates and frees many arrays of a megabyte or more (the all-panel matrix
and its inverse, per-robot right-hand sides). With glibc's default settings an allocation of
that size is a fresh ``mmap`` (or the heap top is trimmed after the free), so every cycle
touches new pages: about 2000 page faults per cycle at 100 robots (exact solver) and 3300 at
1000 (local solver), 8-10 % of the cycle in the virtual machines we measured on, where page
faults are dear. :func:`retain_freed_memory` raises glibc's mmap and trim thresholds so that
freed memory stays in the process and is reused.

It changes the allocator of the whole process, so the library never calls it on its own; the
``panelnav run`` and ``panelnav bench`` commands and the planner benchmark do, and a research
script may.
"""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 << 20
"""Allocations below this come from the heap (glibc's largest allowed value, 32 MiB)."""
TRIM_THRESHOLD_BYTES = 128 << 20
"""Free memory at the heap top kept before any is returned to the system, 128 MiB."""


def retain_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse (process-wide; see the module docstring).

    Sets ``M_MMAP_THRESHOLD`` to :data:`MMAP_THRESHOLD_BYTES` and ``M_TRIM_THRESHOLD`` to
    :data:`TRIM_THRESHOLD_BYTES` with ``mallopt``. The process then holds on to up to
    128 MiB of freed heap memory.

    Returns:
        True if both settings were applied; False where the C library is not glibc (the
        call then changes nothing).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    applied = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    return bool(applied and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1)
