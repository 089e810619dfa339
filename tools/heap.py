"""The C heap of this process (glibc ``mallinfo2``): what it holds in use and free; NaN without glibc."""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache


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
        return libc
    except (OSError, AttributeError):  # not glibc, or older than 2.33
        return None


def malloc_mb() -> tuple[float, float]:
    """The C heap (every arena): MB in use (numpy's arrays, GTSAM, OpenCV, SciPy's trees; not Python's small
    objects, which live in their own arenas) and MB free inside it (fragmentation)."""
    libc = _libc()
    if libc is None:
        return float("nan"), float("nan")
    m = libc.mallinfo2()
    return (m.uordblks + m.hblkhd) / 2**20, m.fordblks / 2**20
