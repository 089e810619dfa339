"""Compiled loops of the contact coder (numba): the quadtree's context model and the coder's exact groups.

:mod:`protocol.contacts` defines the format; these are its per-node and per-bit loops, which numpy could only
vectorise with many temporary arrays. Encoder and decoder share them, so both see the same contexts.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

PROB_BITS = 12
PROB_ONE = 1 << PROB_BITS
P_MIN = 16
CTX_PER_LEVEL = 128  # 4 children x 4 sibling counts x 8 neighbour patterns
GROUP = 5  # coded bits whose exact sub-interval fits an int64: 4096^5 = 2^60


@numba.njit(cache=True)
def level_layout(
    pr: NDArray[np.int64], pb: NDArray[np.int64], level: NDArray[np.int64], n_r: int, n_b: int, depth: int, dense_limit: int
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]:
    """For occupied parents (pr[i], pb[i]) of children at level[i]: which of their 4 children (range-major) lie
    inside the image, each child's context before the sibling count (level * 128 + child * 32 + the occupied
    parent-level neighbours on the child's side: vertical * 4 + horizontal * 2 + diagonal), and each parent's
    last valid child. Neighbours count among the given parents of the same level; each level's parent grid is
    padded by one cell all round, so neighbours never alias. Grids of up to ``dense_limit`` cells (all levels)
    are looked up directly, larger (huge, sparse images) by binary search."""
    n = pr.shape[0]
    heights = np.empty(depth + 1, np.int64)
    widths = np.empty(depth + 1, np.int64)
    offsets = np.zeros(depth + 2, np.int64)
    for lv in range(depth + 1):
        heights[lv] = ((n_r - 1) >> (lv + 1)) + 3
        widths[lv] = ((n_b - 1) >> (lv + 1)) + 3
        offsets[lv + 1] = offsets[lv] + heights[lv] * widths[lv]
    lin = np.empty(n, np.int64)
    for i in range(n):
        lin[i] = offsets[level[i]] + (pr[i] + 1) * widths[level[i]] + pb[i] + 1
    dense = offsets[depth + 1] <= dense_limit
    grid = np.zeros(offsets[depth + 1] if dense else 1, np.bool_)
    table = np.sort(lin) if not dense else lin[:0]
    if dense:
        for i in range(n):
            grid[lin[i]] = True
    valid = np.zeros((n, 4), np.bool_)
    ctx = np.zeros((n, 4), np.int64)
    last = np.zeros(n, np.int64)
    for i in range(n):
        lv, w = level[i], widths[level[i]]
        rows_lim = ((n_r - 1) >> lv) + 1
        cols_lim = ((n_b - 1) >> lv) + 1
        for child in range(4):
            dr, db = child >> 1, child & 1
            sr, sb = 2 * dr - 1, 2 * db - 1  # the child's side: -1 or +1 in range and beam
            q_v, q_h, q_d = lin[i] + sr * w, lin[i] + sb, lin[i] + sr * w + sb
            if dense:
                v, h, d = grid[q_v], grid[q_h], grid[q_d]
            else:
                v = table[min(np.searchsorted(table, q_v), n - 1)] == q_v
                h = table[min(np.searchsorted(table, q_h), n - 1)] == q_h
                d = table[min(np.searchsorted(table, q_d), n - 1)] == q_d
            ctx[i, child] = lv * CTX_PER_LEVEL + child * 32 + 4 * v + 2 * h + d
            if 2 * pr[i] + dr < rows_lim and 2 * pb[i] + db < cols_lim:
                valid[i, child] = True
                last[i] = child
    return valid, ctx, last


@numba.njit(cache=True)
def adaptive_p_zero(bits: NDArray[np.int64], ctxs: NDArray[np.int64], n_contexts: int) -> NDArray[np.int64]:
    """P(0) of every bit (12-bit, Krichevsky-Trofimov, clipped to [P_MIN, 4096 - P_MIN]) from the counts of the
    earlier bits in its context: what the decoder knows when it reaches the bit."""
    n0 = np.zeros(n_contexts, np.int64)
    n1 = np.zeros(n_contexts, np.int64)
    p0 = np.empty(bits.shape[0], np.int64)
    for i in range(bits.shape[0]):
        c = ctxs[i]
        z, o = n0[c], n1[c]
        p = ((2 * z + 1) << PROB_BITS) // (2 * (z + o) + 2)
        p0[i] = min(max(p, P_MIN), PROB_ONE - P_MIN)
        if bits[i]:
            n1[c] = o + 1
        else:
            n0[c] = z + 1
    return p0


@numba.njit(cache=True)
def group_intervals(bits: NDArray[np.int64], p0: NDArray[np.int64], n_groups: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each group of GROUP bits' exact sub-interval (low, width) in units of 4096^-GROUP: bit 0 takes the lower
    p0/4096 of the interval, bit 1 the rest; bits past the end (padding) are certain (width 1)."""
    low = np.zeros(n_groups, np.int64)
    width = np.ones(n_groups, np.int64)
    for g in range(n_groups):
        lo, wd = 0, 1
        for j in range(GROUP):
            k = g * GROUP + j
            if k < bits.shape[0]:
                if bits[k]:
                    lo, wd = (lo << PROB_BITS) + wd * p0[k], wd * (PROB_ONE - p0[k])
                else:
                    lo, wd = lo << PROB_BITS, wd * p0[k]
            else:
                lo, wd = lo << PROB_BITS, wd * PROB_ONE
        low[g], width[g] = lo, wd
    return low, width


@numba.njit(cache=True)
def decisions(
    keys: NDArray[np.int64], r: NDArray[np.int64], b: NDArray[np.int64], depth: int, n_r: int, n_b: int, dense_limit: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Every coded child bit of the occupancy quadtree in decoding order (root level first, each level's parents
    in Morton order), with its context, from the cells (r, b) sorted by their Morton ``keys``. A child outside the
    image is not coded, nor is a parent's last valid child when its other children were all empty."""
    n = keys.shape[0]
    n_par = 0
    for lv in range(depth - 1, -1, -1):  # count the occupied parents of each child level
        for i in range(n):
            if i == 0 or (keys[i] >> (2 * lv + 2)) != (keys[i - 1] >> (2 * lv + 2)):
                n_par += 1
    pr = np.empty(n_par, np.int64)
    pb = np.empty(n_par, np.int64)
    lev = np.empty(n_par, np.int64)
    pattern = np.zeros(n_par, np.int64)
    k = -1
    for lv in range(depth - 1, -1, -1):
        for i in range(n):
            if i == 0 or (keys[i] >> (2 * lv + 2)) != (keys[i - 1] >> (2 * lv + 2)):
                k += 1
                pr[k], pb[k], lev[k] = r[i] >> (lv + 1), b[i] >> (lv + 1), lv
            pattern[k] |= 1 << ((keys[i] >> (2 * lv)) & 3)
    valid, ctx, last = level_layout(pr, pb, lev, n_r, n_b, depth, dense_limit)
    bits = np.empty(4 * n_par, np.int64)
    ctxs = np.empty(4 * n_par, np.int64)
    m = 0
    for k in range(n_par):
        ones = 0
        for child in range(4):
            bit = (pattern[k] >> child) & 1
            if valid[k, child] and not (child == last[k] and ones == 0):
                bits[m] = bit
                ctxs[m] = ctx[k, child] + 8 * ones
                m += 1
            ones += bit
    return bits[:m], ctxs[:m]
