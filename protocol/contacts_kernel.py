"""Compiled loops of the contact coder (numba): the quadtree's context model and the encoder's range coder.

:mod:`protocol.contacts` defines the format; these are its per-node and per-bit loops, which numpy could only
vectorise with many temporary arrays. Encoder and decoder share the context model, so both see the same contexts.
The encoder's numbers (a 272-bit low register, ranges below 2^272, chunk intervals below 2^240) are little-endian
arrays of limbs: 30-bit limbs while a chunk's interval is composed from its groups (60 bits = 2 limbs, so the
shifts between groups move whole limbs), bytes in the coder (it renormalises by whole bytes).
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
CHUNK = 4 * GROUP  # coded bits per exact chunk
CHUNK_SHIFT = PROB_BITS * CHUNK  # a chunk's interval is in units of 2^-240 of the range
RANGE_BITS = CHUNK_SHIFT + 24  # range >= 2^264 at every chunk start: truncating it costs < 2^-24 per chunk
WINDOW_BITS = RANGE_BITS + 8  # the encoder's low register; bytes above it are final but for carries
_LIMB = 30
_LIMB_MASK = (1 << _LIMB) - 1
_GROUP_LIMBS = GROUP * PROB_BITS // _LIMB  # 2: a group's low end; its width (<= 2^60) may need a third
_CHUNK_BYTES = CHUNK_SHIFT // 8  # 30
_WINDOW_BYTES = WINDOW_BITS // 8  # 34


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


@numba.njit(cache=True)
def _times_group(x: NDArray[np.int64], n: int, w: int, out: NDArray[np.int64]) -> None:
    """out[: n + 3] = x[:n] * w, in normalised 30-bit limbs (w <= 2^60)."""
    out[: n + _GROUP_LIMBS + 1] = 0
    for j in range(_GROUP_LIMBS + 1):
        wj = (w >> (_LIMB * j)) & _LIMB_MASK
        if wj:
            for i in range(n):
                out[i + j] += x[i] * wj
    carry = 0
    for i in range(n + _GROUP_LIMBS + 1):
        v = out[i] + carry
        out[i] = v & _LIMB_MASK
        carry = v >> _LIMB


@numba.njit(cache=True)
def _chunk_interval(
    low: NDArray[np.int64],
    width: NDArray[np.int64],
    g: int,
    c_low: NDArray[np.int64],
    c_width: NDArray[np.int64],
    x: NDArray[np.int64],
    y: NDArray[np.int64],
) -> None:
    """The exact sub-interval of the chunk of groups g..g+3 as bytes (30 each): low = sum_i low_i * prod_{j<i}
    width_j * 2^(60 (3 - i)) and width = prod_i width_i, the second group nested in the first and so on
    (x, y: scratch limbs)."""
    for which in range(2):  # 0: the interval's low end (Horner from the last group), 1: its width
        x[:] = 0
        last = (low if which == 0 else width)[g + 3]
        for k in range(_GROUP_LIMBS + 1):
            x[k] = (last >> (_LIMB * k)) & _LIMB_MASK
        n = _GROUP_LIMBS + 1
        for i in range(2, -1, -1):
            _times_group(x, n, width[g + i], y)
            n += _GROUP_LIMBS + 1
            if which == 0:  # + low_i * 2^(60 (3 - i)): limbs from (3 - i) * 4 up
                carry, at = 0, (3 - i) * _GROUP_LIMBS
                for k in range(n - at):
                    add = (low[g + i] >> (_LIMB * k)) & _LIMB_MASK if k < _GROUP_LIMBS else 0
                    v = y[at + k] + add + carry
                    y[at + k] = v & _LIMB_MASK
                    carry = v >> _LIMB
            x[:n] = y[:n]
        dst = c_low if which == 0 else c_width
        acc, held, j = 0, 0, 0
        for k in range(n):  # 30-bit limbs to bytes
            acc |= x[k] << held
            held += _LIMB
            while held >= 8 and j < _CHUNK_BYTES:
                dst[j] = acc & 0xFF
                acc >>= 8
                held -= 8
                j += 1


@numba.njit(cache=True)
def range_code(bits: NDArray[np.int64], p0: NDArray[np.int64]) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]]:
    """Range-code the bits (P(0) of each in p0) chunk by chunk: before each chunk the range is renormalised by
    whole bytes to >= 2^RANGE_BITS, the bytes above the low register going out (carries run back into them),
    and truncated to a multiple of 2^CHUNK_SHIFT; then the chunk's exact interval scales it. Returns the bytes
    out, the low register (34 bytes) and the range (34 bytes), both little-endian."""
    n_groups = -(-bits.shape[0] // CHUNK) * (CHUNK // GROUP)
    g_low, g_width = group_intervals(bits, p0, n_groups)
    n_chunks = n_groups // (CHUNK // GROUP)
    out = np.zeros((n_chunks + 1) * _WINDOW_BYTES, np.int64)
    n_out = 0
    low = np.zeros(_WINDOW_BYTES + 1, np.int64)  # the top byte holds a carry out of the register
    rng = np.zeros(_WINDOW_BYTES, np.int64)
    rng[0] = 1
    c_low = np.zeros(_CHUNK_BYTES, np.int64)
    c_width = np.zeros(_CHUNK_BYTES, np.int64)
    x = np.zeros(4 * (_GROUP_LIMBS + 1), np.int64)
    y = np.zeros(4 * (_GROUP_LIMBS + 1), np.int64)
    for c in range(n_chunks):
        if rng[_WINDOW_BYTES - 1] == 0:  # range < 2^264: renormalise by s bytes to 2^264..2^272
            top = _WINDOW_BYTES - 1
            while rng[top] == 0:
                top -= 1
            bit_length = 8 * top
            v = rng[top]
            while v:
                bit_length += 1
                v >>= 1
            s = (WINDOW_BITS - bit_length) >> 3
            for k in range(s):  # low's top s bytes go out, most significant first
                out[n_out] = low[_WINDOW_BYTES - 1 - k]
                n_out += 1
            for k in range(_WINDOW_BYTES - 1, -1, -1):
                low[k] = low[k - s] if k >= s else 0
                rng[k] = rng[k - s] if k >= s else 0
        t = rng[30] | (rng[31] << 8) | (rng[32] << 16) | (rng[33] << 24)  # range >> 240, the rest truncated
        _chunk_interval(g_low, g_width, 4 * c, c_low, c_width, x, y)
        carry = 0
        for k in range(_WINDOW_BYTES + 1):
            v = low[k] + (t * c_low[k] if k < _CHUNK_BYTES else 0) + carry
            low[k] = v & 0xFF
            carry = v >> 8
        carry = 0
        for k in range(_WINDOW_BYTES):
            v = (t * c_width[k] if k < _CHUNK_BYTES else 0) + carry
            rng[k] = v & 0xFF
            carry = v >> 8
        if low[_WINDOW_BYTES]:  # a carry out of the register: into the bytes already out
            low[_WINDOW_BYTES] = 0
            i = n_out - 1
            while out[i] == 0xFF:
                out[i] = 0
                i -= 1
            out[i] += 1
    return out[:n_out].astype(np.uint8), low[:_WINDOW_BYTES].astype(np.uint8), rng.astype(np.uint8)
