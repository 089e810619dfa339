"""The C heap's accounting (the long-mission benchmark splits RSS with it)."""

from __future__ import annotations

import numpy as np
import pytest

from tools.heap import malloc_mb


def test_malloc_counts_a_numpy_array_in_the_c_heap() -> None:
    """An array's buffer is C heap in use while it lives (the long mission's split of RSS relies on it)."""
    before, _ = malloc_mb()
    block = np.ones(50 * 2**20 // 8)  # 50 MB
    during, _ = malloc_mb()
    del block
    after, _ = malloc_mb()
    assert during - before == pytest.approx(50.0, abs=2.0)
    assert during - after == pytest.approx(50.0, abs=2.0)
