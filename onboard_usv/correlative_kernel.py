"""Compiled loops of the correlative search (numba): a batch of branch-and-bound nodes split into their
children, and each node's bound.

:mod:`onboard_usv.correlative` defines both: a node (level, rotation, tx, ty) splits into the children its
level's steps give, those inside the window kept, grouped by level (lowest first), then in node order, then in
step order; its bound is the sum, over its rotated source points, of the cells of its level of the pyramid the
points fall in. Numpy needs an index array of nodes x points for that gather and a pass per level for the
split; these loops read the cells and write the children directly.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def split_nodes(
    nodes: NDArray[np.int64], steps: NDArray[np.int64], counts: NDArray[np.int64], n_rot: int, t_hi_x: int, t_hi_y: int
) -> NDArray[np.int64]:
    """The children of ``nodes`` (n, 4): node + ``steps[level, s]`` for s < ``counts[level]``, kept when the
    rotation is below ``n_rot`` and the translation at most (``t_hi_x``, ``t_hi_y``); ordered by level, node,
    step."""
    total = 0
    for i in range(nodes.shape[0]):
        total += counts[nodes[i, 0]]
    out = np.empty((total, 4), np.int64)
    k = 0
    for level in range(counts.size):
        if counts[level] == 0:
            continue
        for i in range(nodes.shape[0]):
            if nodes[i, 0] != level:
                continue
            for s in range(counts[level]):
                rot = nodes[i, 1] + steps[level, s, 1]
                tx = nodes[i, 2] + steps[level, s, 2]
                ty = nodes[i, 3] + steps[level, s, 3]
                if rot < n_rot and tx <= t_hi_x and ty <= t_hi_y:
                    out[k, 0] = level + steps[level, s, 0]
                    out[k, 1] = rot
                    out[k, 2] = tx
                    out[k, 3] = ty
                    k += 1
    return out[:k]


@numba.njit(cache=True)
def node_bounds(
    pyramid: NDArray[np.uint8],
    flat: NDArray[np.int32],
    nodes: NDArray[np.int64],
    rot_log2: NDArray[np.int64],
    level_cells: int,
    width: int,
) -> NDArray[np.int32]:
    """For each node (level, rotation, tx, ty): the sum of ``pyramid`` (flattened; ``level_cells`` cells per
    level, rows ``width`` long) at ``flat[ref] + level * level_cells + tx * width + ty``, ``ref`` the node's
    middle rotation (its first plus half its block of ``2^rot_log2[level]``), indexes clipped to the array (as
    ``np.take(..., mode="clip")``)."""
    out = np.empty(nodes.shape[0], np.int32)
    last = pyramid.size - 1
    for i in range(nodes.shape[0]):
        m = rot_log2[nodes[i, 0]]
        ref = nodes[i, 1] + ((1 << (m - 1)) if m > 0 else 0)
        row = flat[ref]
        o = nodes[i, 0] * level_cells + nodes[i, 2] * width + nodes[i, 3]
        s = 0
        for j in range(row.size):
            k = row[j] + o
            s += pyramid[min(max(k, 0), last)]
        out[i] = s
    return out
