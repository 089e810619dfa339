"""The C heap: its accounting, and free pages handed back to the system."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.long_mission import rss_mb
from tools.heap import malloc_mb, release_free


def test_malloc_counts_a_numpy_array_in_the_c_heap() -> None:
    """An array's buffer is C heap in use while it lives (the long mission's split of RSS relies on it)."""
    before, _ = malloc_mb()
    block = np.ones(50 * 2**20 // 8)  # 50 MB
    during, _ = malloc_mb()
    del block
    after, _ = malloc_mb()
    assert during - before == pytest.approx(50.0, abs=2.0)
    assert during - after == pytest.approx(50.0, abs=2.0)


def test_free_pages_between_live_blocks_go_back_to_the_system() -> None:
    """Blocks below glibc's mmap threshold come from the heap; freeing nine in ten leaves the pages resident
    (the live tenth pins the heap's top) until ``release_free`` hands them back."""
    blocks = [np.ones(100 * 1024 // 8) for _ in range(2000)]  # 2,000 x 100 kB
    keep = blocks[::10]
    del blocks
    held = rss_mb()
    release_free()
    assert held - rss_mb() > 100.0  # of the ~176 MB freed
    assert len(keep) == 200
