"""Compiled loop of the correlative search (numba): the bound of each branch-and-bound node.

:func:`onboard_usv.correlative._bounds` defines it: the sum, over a node's rotated source points, of the grid
cells of its level of the pyramid the points fall in. Numpy needs an index array of nodes x points for that
gather; this loop reads the cells directly.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def node_bounds(
    pyramid: NDArray[np.uint8], flat: NDArray[np.int32], ref: NDArray[np.int64], offset: NDArray[np.int64]
) -> NDArray[np.int32]:
    """For each node i: the sum of ``pyramid`` (flattened) at ``flat[ref[i]] + offset[i]``, indexes clipped to
    the array (as ``np.take(..., mode="clip")``)."""
    out = np.empty(len(ref), np.int32)
    last = pyramid.size - 1
    for i in range(len(ref)):
        row = flat[ref[i]]
        o = offset[i]
        s = 0
        for j in range(row.size):
            k = row[j] + o
            s += pyramid[min(max(k, 0), last)]
        out[i] = s
    return out
