"""Keep freed memory in the process (glibc): large per-snapshot arrays are then reused instead of being
returned to the kernel and page-faulted in again, which on this machine kind costs up to 1.5 s of
system time per snapshot (docs/PERFORMANCE.md). Called by the CLI and the benchmarks, never on import."""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4


def keep_freed_memory() -> bool:
    """mallopt(M_MMAP_MAX=0, M_TRIM_THRESHOLD=2^31-1, M_TOP_PAD=256 MiB); True when glibc accepted it."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        return bool(libc.mallopt(M_MMAP_MAX, 0) and libc.mallopt(M_TRIM_THRESHOLD, 2**31 - 1)
                    and libc.mallopt(M_TOP_PAD, 256 << 20))
    except (OSError, AttributeError):
        return False


def return_freed_memory() -> bool:
    """Undo keep_freed_memory (glibc's defaults: large blocks mmapped, the heap trimmed) and hand what is
    free back now: for the report, which holds a few large arrays once instead of churning per snapshot,
    so that its peak is its working set rather than the high-water mark of the heap."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = bool(libc.mallopt(M_MMAP_MAX, 65536) and libc.mallopt(M_TRIM_THRESHOLD, 128 * 1024)
                  and libc.mallopt(M_TOP_PAD, 0))
        libc.malloc_trim(0)
        return ok
    except (OSError, AttributeError):
        return False
