"""Compiled loops of the correlative search (numba): each branch-and-bound node's bound, and the best-first search.

:mod:`onboard_usv.correlative` defines both. A node (level, rotation, tx, ty) splits into the children its level's
steps give, those inside the window kept; its bound is the sum, over its rotated source points, of the cells of its
level of the pyramid the points fall in. The search keeps its open nodes in a binary heap ordered by bound (highest
first; of equal bounds the earlier pushed), takes a batch of the best above the best leaf so far, scores all their
children and goes on until no open node's bound is above the best leaf.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

_ROW = 6  # a heap row: bound, push order, level, rotation, tx, ty


@numba.njit(cache=True, inline="always")
def _bound(
    pyramid: NDArray[np.uint8],
    flat: NDArray[np.int32],
    rot_log2: NDArray[np.int64],
    level_cells: int,
    width: int,
    level: int,
    rot: int,
    tx: int,
    ty: int,
) -> int:
    m = rot_log2[level]
    row = flat[rot + ((1 << (m - 1)) if m > 0 else 0)]  # the block's middle rotation
    o = level * level_cells + tx * width + ty
    last = pyramid.size - 1
    s = 0
    for j in range(row.size):
        s += pyramid[min(max(row[j] + o, 0), last)]
    return s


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
    for i in range(nodes.shape[0]):
        out[i] = _bound(pyramid, flat, rot_log2, level_cells, width, nodes[i, 0], nodes[i, 1], nodes[i, 2], nodes[i, 3])
    return out


@numba.njit(cache=True, inline="always")
def _within(
    schedule: NDArray[np.int64], n_rot: int, full_turn: bool, away: NDArray[np.int64], level: int, rot: int, tx: int, ty: int
) -> bool:
    cells, rots = away[0], away[1]
    tb, rb = 1 << schedule[level, 0], 1 << schedule[level, 1]
    d = rot - (away[3] - rots)
    if full_turn:
        d %= n_rot
    return bool(
        tx >= away[4] - cells
        and tx + tb - 1 <= away[4] + cells
        and ty >= away[5] - cells
        and ty + tb - 1 <= away[5] + cells
        and d >= 0
        and d + rb - 1 <= 2 * rots
    )


@numba.njit(cache=True)
def nodes_within(
    schedule: NDArray[np.int64], n_rot: int, full_turn: bool, away: NDArray[np.int64], nodes: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """(n,) whether every pose of each node (a block of rotations x translations, ``schedule`` per level: log2 of
    the translation and of the rotation block) lies within ``away[0]`` cells and ``away[1]`` rotations of the leaf
    ``away[2:]`` (rotations wrapping around with ``full_turn``)."""
    out = np.empty(nodes.shape[0], np.bool_)
    for i in range(nodes.shape[0]):
        out[i] = _within(schedule, n_rot, full_turn, away, nodes[i, 0], nodes[i, 1], nodes[i, 2], nodes[i, 3])
    return out


@numba.njit(cache=True, inline="always")
def _ranks_before(h: NDArray[np.int64], i: int, j: int) -> bool:
    return bool(h[i, 0] > h[j, 0] or (h[i, 0] == h[j, 0] and h[i, 1] < h[j, 1]))


@numba.njit(cache=True, inline="always")
def _swap(h: NDArray[np.int64], i: int, j: int) -> None:
    for c in range(_ROW):
        h[i, c], h[j, c] = h[j, c], h[i, c]


@numba.njit(cache=True)
def _append(rows: NDArray[np.int64], count: int, row: NDArray[np.int64]) -> NDArray[np.int64]:
    """Put ``row`` after the first ``count`` rows of ``rows`` (grown when full); the array."""
    if count == rows.shape[0]:
        grown = np.empty((2 * count, _ROW), np.int64)
        grown[:count] = rows[:count]
        rows = grown
    rows[count] = row
    return rows


@numba.njit(cache=True)
def _push(h: NDArray[np.int64], size: int, row: NDArray[np.int64]) -> NDArray[np.int64]:
    """Add ``row`` to the heap of ``size`` rows in ``h`` (grown when full); the heap's array."""
    h = _append(h, size, row)
    i = size
    while i > 0 and _ranks_before(h, i, (i - 1) // 2):
        _swap(h, i, (i - 1) // 2)
        i = (i - 1) // 2
    return h


@numba.njit(cache=True)
def _pop(h: NDArray[np.int64], size: int) -> None:
    """Remove the first row of the heap of ``size`` rows."""
    size -= 1
    h[0] = h[size]
    i = 0
    while True:
        first = i
        for c in (2 * i + 1, 2 * i + 2):
            if c < size and _ranks_before(h, c, first):
                first = c
        if first == i:
            return
        _swap(h, i, first)
        i = first


Space = tuple[
    NDArray[np.uint8],
    NDArray[np.int32],
    NDArray[np.int64],
    int,
    int,
    NDArray[np.int64],
    NDArray[np.int64],
    int,
    NDArray[np.int64],
    bool,
]
"""A search's poses: the flattened pyramid, the rotated points' offsets into a level, per level log2 of the
translation and rotation block, the cells of one level, a row's length, per level the offsets to its children
(levels, 8, 4) and their counts, the rotations, the window's last translation, whether rotations wrap around."""


@numba.njit(cache=True)
def best_first(
    space: Space,
    nodes: NDArray[np.int64],
    bound: NDArray[np.int64],
    batch_size: int,
    best: int,
    best_node: NDArray[np.int64],
    away: NDArray[np.int64],
    keep_ratio: float,
) -> tuple[int, NDArray[np.int64], int, NDArray[np.int64]]:
    """Best-first search over ``space`` from ``nodes`` (with their ``bound``) for the best leaf scoring more than
    ``best``: (its score, the leaf (``best_node`` when none), nodes scored, and with ``keep_ratio`` > 0 the leaves
    scored and the nodes never expanded whose bound reached ``keep_ratio`` of the final best, as rows of (bound, 0,
    level, rotation, tx, ty)). With ``away`` = (cells, rotations, level, rotation, tx, ty) of a leaf (cells >= 0),
    children wholly within that many cells and rotations of it are left out."""
    pyramid, flat, schedule, level_cells, width, steps, counts, n_rot, t_hi, full_turn = space
    rot_log2 = schedule[:, 1].copy()
    keep = keep_ratio > 0.0
    heap = np.empty((max(16, 2 * nodes.shape[0]), _ROW), np.int64)
    held = np.empty((16, _ROW), np.int64)  # with keep: leaves scored and nodes never expanded
    size = n_held = 0
    row = np.zeros(_ROW, np.int64)
    for i in range(nodes.shape[0]):
        row[0], row[1] = bound[i], i
        row[2:] = nodes[i]
        if bound[i] > best:
            heap = _push(heap, size, row)
            size += 1
        elif keep:
            held = _append(held, n_held, row)
            n_held += 1
    pushed = nodes.shape[0]
    scored = nodes.shape[0]
    best_node = best_node.copy()
    batch = np.empty((batch_size, 4), np.int64)
    children = np.empty((8 * batch_size, _ROW), np.int64)
    while size > 0 and heap[0, 0] > best:
        taken = 0
        while taken < batch_size and size > 0 and heap[0, 0] > best:
            batch[taken] = heap[0, 2:]
            _pop(heap, size)
            size -= 1
            taken += 1
        n_children = 0
        for b in range(taken):
            level = batch[b, 0]
            for s in range(counts[level]):
                lv, rot = level + steps[level, s, 0], batch[b, 1] + steps[level, s, 1]
                tx, ty = batch[b, 2] + steps[level, s, 2], batch[b, 3] + steps[level, s, 3]
                if rot >= n_rot or tx > t_hi[0] or ty > t_hi[1]:
                    continue
                if away[0] >= 0 and _within(schedule, n_rot, full_turn, away, lv, rot, tx, ty):
                    continue
                value = _bound(pyramid, flat, rot_log2, level_cells, width, lv, rot, tx, ty)
                scored += 1
                children[n_children, 0], children[n_children, 1] = value, pushed
                children[n_children, 2], children[n_children, 3] = lv, rot
                children[n_children, 4], children[n_children, 5] = tx, ty
                pushed += 1
                n_children += 1
        for c in range(n_children):  # the batch's best leaf first: what is pushed is then above it
            if children[c, 2] == 0 and children[c, 0] > best:
                best = children[c, 0]
                best_node[:] = children[c, 2:]
        for c in range(n_children):
            if children[c, 2] > 0 and children[c, 0] > best:
                heap = _push(heap, size, children[c])
                size += 1
            elif keep:
                held = _append(held, n_held, children[c])
                n_held += 1
    if not keep:
        return best, best_node, scored, held[:0]
    for i in range(size):
        held = _append(held, n_held, heap[i])
        n_held += 1
    low = keep_ratio * best
    out = np.empty((n_held, _ROW), np.int64)
    k = 0
    for i in range(n_held):
        if held[i, 0] >= low:
            out[k] = held[i]
            out[k, 1] = 0
            k += 1
    return best, best_node, scored, out[:k]
