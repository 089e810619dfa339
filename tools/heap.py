"""The C heap of this process (glibc): what it holds, and handing its free pages back to the system.

A long run allocates and frees numpy arrays of many sizes (score grids, submaps, scans); glibc keeps what is
freed in its arenas, so the resident set grows with fragmentation although nothing is held. ``release_free``
(``malloc_trim``) returns the free pages; the run loop calls it every ``TRIM_EVERY_S`` of the run's clock. Both
are no-ops without glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache

TRIM_EVERY_S = 60.0


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")
    ]


@cache
def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallinfo2.restype = _MallInfo2
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        return libc
    except (OSError, AttributeError):  # not glibc, or older than 2.33
        return None


def malloc_mb() -> tuple[float, float]:
    """The C heap (every arena): MB in use (numpy's arrays, GTSAM, OpenCV, SciPy's trees; not Python's small
    objects, which live in their own arenas) and MB free in it (fragmentation; after ``release_free`` its whole
    pages are no longer resident). NaN without glibc."""
    libc = _libc()
    if libc is None:
        return float("nan"), float("nan")
    m = libc.mallinfo2()
    return (m.uordblks + m.hblkhd) / 2**20, m.fordblks / 2**20


def release_free() -> None:
    """Return the heap's free pages to the system (glibc ``malloc_trim``)."""
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)
