"""The C allocator's settings for the generator's array work (performance only).

glibc's malloc serves a block above its mmap threshold (128 KB at first, then raised as blocks
are freed) by a fresh mmap, and returns freed heap above its trim threshold to the system: the
covers' numpy arrays (a few MB per level of boxes) then pay for fresh, zeroed pages again and
again. With the mmap threshold at 32 MB and the trim threshold at 256 MB they reuse the heap:
the bicycle's cover stage took 2.5-2.6 s instead of 3.8-4.3 s in one process (either setting
alone made it slower, 5.1-6.6 s, since setting one stops glibc adjusting the other). At most
256 MB of freed memory stays with the process. Elsewhere (no glibc) nothing changes."""

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3   # glibc's mallopt parameters (malloc.h)
MMAP_THRESHOLD = 32 << 20                     # glibc's largest allowed value on 64-bit systems
TRIM_THRESHOLD = 256 << 20


def tune_allocator() -> bool:
    """Set both thresholds (forked dask workers inherit them); True if glibc took them."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
