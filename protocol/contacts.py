"""Strictly lossless compression of sonar contact cells for the acoustic modem.

Blob layout (all integers unsigned LEB128 varints)::

    version (1 byte) | nRanges | nBeams | N (contact count) | payload

``N == 0`` and ``N == nRanges * nBeams`` (the full image) have no payload. Otherwise the payload is an
adaptive binary range code (the LZMA bit coder: 11-bit probabilities, 32-bit range, carry cache) of the
contacts' *occupancy quadtree*: the image is padded to a 2^D x 2^D square and, level by level from the
root, every occupied node codes which of its 4 children (range-major: (0,0) (0,1) (1,0) (1,1)) hold a contact.
Children lying wholly outside the declared shape are not coded (they are empty), nor is the last possible
child of a node whose other children were all empty (it must be occupied). Each child bit has its own
adaptive probability per (level, child index, occupied siblings so far). The decoder reads exactly the
bytes the encoder wrote.

Why a quadtree rather than the paper's rectangles: on CFAR output (speckled arcs and blobs) greedy maximal
rectangles are mostly 1-3 cells, so coding rectangle corners plus sizes costs 20-40 % more than coding the
occupancy tree directly, which captures the same 2-D clustering hierarchically. ``rectangles`` (the paper's
decomposition) is kept for the size comparison in :func:`size_table`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from protocol.errors import FrameError

FORMAT_VERSION = 1
MAX_SIDE = 65535
MAX_CONTACTS = 1 << 24  # decoder refuses more cells than this (16.7 M; 256 MB as int64 pairs)

_PROB_BITS = 11
_PROB_ONE = 1 << _PROB_BITS
_ADAPT_SHIFT = 4
_TOP = 1 << 24
_MASK32 = 0xFFFFFFFF


# ----------------------------------------------------------------------------------------------- varints
def _put_varint(out: bytearray, value: int) -> None:
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)


def _get_varint(blob: bytes, pos: int, what: str) -> tuple[int, int]:
    value, shift = 0, 0
    for i in range(pos, min(len(blob), pos + 5)):
        byte = blob[i]
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, i + 1
        shift += 7
    raise FrameError(f"contacts blob: truncated or overlong varint for {what} at byte {pos}")


# ------------------------------------------------------------------------------------------ validation
def _check_shape(shape: tuple[int, int]) -> tuple[int, int]:
    if len(shape) != 2:
        raise FrameError(f"contacts: shape must be (nRanges, nBeams), got {shape!r}")
    n_r, n_b = int(shape[0]), int(shape[1])
    if not (1 <= n_r <= MAX_SIDE and 1 <= n_b <= MAX_SIDE):
        raise FrameError(f"contacts: shape {n_r}x{n_b} outside 1..{MAX_SIDE} per side")
    return n_r, n_b


def _canonical_cells(cells: NDArray, shape: tuple[int, int]) -> NDArray[np.int64]:
    """Sorted unique (range, beam) rows, checked to lie inside ``shape``."""
    c = np.asarray(cells)
    if c.size == 0:
        return np.zeros((0, 2), np.int64)
    if c.ndim != 2 or c.shape[1] != 2 or not np.issubdtype(c.dtype, np.integer):
        raise FrameError(f"contacts: cells must be an (N, 2) integer array, got {c.dtype} {c.shape}")
    c = c.astype(np.int64, copy=False)
    if c.min() < 0 or c[:, 0].max() >= shape[0] or c[:, 1].max() >= shape[1]:
        raise FrameError(f"contacts: a cell lies outside the {shape[0]}x{shape[1]} image")
    return np.unique(c, axis=0)


# ---------------------------------------------------------------------------------------- morton order
def _interleave(r: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    """Z-order key: bit i of r goes to bit 2i+1, bit i of b to bit 2i (child index = 2*r_bit + b_bit)."""
    key = np.zeros_like(r)
    for i in range(16):
        key |= ((r >> i) & 1) << (2 * i + 1) | ((b >> i) & 1) << (2 * i)
    return key


def _deinterleave(key: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    r = np.zeros_like(key)
    b = np.zeros_like(key)
    for i in range(16):
        r |= ((key >> (2 * i + 1)) & 1) << i
        b |= ((key >> (2 * i)) & 1) << i
    return r, b


def _depth(n_r: int, n_b: int) -> int:
    return max(n_r - 1, n_b - 1).bit_length()


def _level_patterns(keys: NDArray[np.int64], depth: int) -> list[NDArray[np.int64]]:
    """For each level from the root, the 4-bit child pattern of every occupied node, in Z order."""
    patterns: list[NDArray[np.int64]] = []
    level_keys = keys  # sorted Z keys of occupied nodes at the finest level
    for _ in range(depth):
        parents = level_keys >> 2
        first = np.ones(len(parents), bool)
        first[1:] = parents[1:] != parents[:-1]
        group = np.cumsum(first) - 1
        pattern = np.zeros(int(group[-1]) + 1, np.int64)
        np.bitwise_or.at(pattern, group, 1 << (level_keys & 3))
        patterns.append(pattern)
        level_keys = parents[first]
    return patterns[::-1]


# ------------------------------------------------------------------------------------------- the coder
def _encode_tree(patterns: list[NDArray[np.int64]], n_r: int, n_b: int, depth: int) -> bytes:
    probs = [_PROB_ONE >> 1] * (depth * 16)
    out = bytearray()
    low, rng, cache, cache_size = 0, _MASK32, 0, 1
    nodes_r, nodes_b = [0], [0]  # coordinates of the occupied nodes at the current level, Z order
    for level in range(depth - 1, -1, -1):  # children live at `level` (0 = cells)
        rows_lim = (n_r - 1 >> level) + 1
        cols_lim = (n_b - 1 >> level) + 1
        ctx_base = level * 16
        next_r: list[int] = []
        next_b: list[int] = []
        for pattern, pr, pb in zip(patterns[depth - 1 - level].tolist(), nodes_r, nodes_b):
            r0, b0 = 2 * pr, 2 * pb
            valid = [(r0 + dr < rows_lim) and (b0 + db < cols_lim) for dr in (0, 1) for db in (0, 1)]
            last = max(i for i in range(4) if valid[i])
            ones = 0
            for child in range(4):
                if not valid[child]:
                    continue
                bit = (pattern >> child) & 1
                if child == last and ones == 0:
                    pass  # forced: an occupied node has at least one occupied child
                else:
                    ctx = ctx_base + 4 * child + ones
                    p = probs[ctx]
                    bound = (rng >> _PROB_BITS) * p
                    if bit:
                        low += bound
                        rng -= bound
                        probs[ctx] = p - (p >> _ADAPT_SHIFT)
                    else:
                        rng = bound
                        probs[ctx] = p + ((_PROB_ONE - p) >> _ADAPT_SHIFT)
                    while rng < _TOP:
                        rng = (rng << 8) & _MASK32
                        if low < 0xFF000000 or low > _MASK32:
                            carry = low >> 32
                            out.append((cache + carry) & 0xFF)
                            out.extend(bytes([(0xFF + carry) & 0xFF]) * (cache_size - 1))
                            cache, cache_size = (low >> 24) & 0xFF, 1
                        else:
                            cache_size += 1
                        low = (low & 0x00FFFFFF) << 8
                if bit:
                    ones += 1
                    next_r.append(r0 + (child >> 1))
                    next_b.append(b0 + (child & 1))
        nodes_r, nodes_b = next_r, next_b
    for _ in range(5):  # flush
        if low < 0xFF000000 or low > _MASK32:
            carry = low >> 32
            out.append((cache + carry) & 0xFF)
            out.extend(bytes([(0xFF + carry) & 0xFF]) * (cache_size - 1))
            cache, cache_size = (low >> 24) & 0xFF, 1
        else:
            cache_size += 1
        low = (low & 0x00FFFFFF) << 8
    return bytes(out[1:])  # the first byte of this coder is always 0; the decoder re-inserts it


def _decode_tree(payload: bytes, n_r: int, n_b: int, depth: int, n_cells: int) -> tuple[list[int], list[int]]:
    data = b"\x00" + payload
    end = len(data)
    if end < 5:
        raise FrameError("contacts blob: range-coded payload shorter than its 4-byte tail")
    code = int.from_bytes(data[1:5], "big")
    pos = 5
    rng = _MASK32
    probs = [_PROB_ONE >> 1] * (depth * 16)
    nodes_r, nodes_b = [0], [0]
    for level in range(depth - 1, -1, -1):
        rows_lim = (n_r - 1 >> level) + 1
        cols_lim = (n_b - 1 >> level) + 1
        ctx_base = level * 16
        next_r: list[int] = []
        next_b: list[int] = []
        for pr, pb in zip(nodes_r, nodes_b):
            r0, b0 = 2 * pr, 2 * pb
            valid = [(r0 + dr < rows_lim) and (b0 + db < cols_lim) for dr in (0, 1) for db in (0, 1)]
            last = max(i for i in range(4) if valid[i])
            ones = 0
            for child in range(4):
                if not valid[child]:
                    continue
                if child == last and ones == 0:
                    bit = 1
                else:
                    ctx = ctx_base + 4 * child + ones
                    p = probs[ctx]
                    bound = (rng >> _PROB_BITS) * p
                    if code < bound:
                        rng = bound
                        probs[ctx] = p + ((_PROB_ONE - p) >> _ADAPT_SHIFT)
                        bit = 0
                    else:
                        code -= bound
                        rng -= bound
                        probs[ctx] = p - (p >> _ADAPT_SHIFT)
                        bit = 1
                    while rng < _TOP:
                        if pos >= end:
                            raise FrameError("contacts blob: payload truncated (range coder ran out of bytes)")
                        rng = (rng << 8) & _MASK32
                        code = ((code << 8) | data[pos]) & _MASK32
                        pos += 1
                if bit:
                    ones += 1
                    next_r.append(r0 + (child >> 1))
                    next_b.append(b0 + (child & 1))
            if len(next_r) > n_cells:
                raise FrameError(f"contacts blob: quadtree holds more nodes than the declared {n_cells} contacts")
        nodes_r, nodes_b = next_r, next_b
    if pos != end:
        raise FrameError(f"contacts blob: {end - pos} unexpected trailing bytes after the payload")
    if len(nodes_r) != n_cells:
        raise FrameError(f"contacts blob: decoded {len(nodes_r)} contacts, header declares {n_cells}")
    return nodes_r, nodes_b


# ----------------------------------------------------------------------------------------- public API
def encode_contacts(cells: NDArray, shape: tuple[int, int]) -> bytes:
    """Losslessly encode the set of contact cells ((N, 2) ints: range index, beam index) of an image of
    ``shape`` = (nRanges, nBeams). Order and duplicates are not kept: the set is."""
    n_r, n_b = _check_shape(shape)
    c = _canonical_cells(cells, (n_r, n_b))
    if len(c) > MAX_CONTACTS:
        raise FrameError(f"contacts: {len(c)} cells exceed the {MAX_CONTACTS} a blob may carry")
    out = bytearray([FORMAT_VERSION])
    for value in (n_r, n_b, len(c)):
        _put_varint(out, value)
    if 0 < len(c) < n_r * n_b:
        depth = _depth(n_r, n_b)
        keys = np.sort(_interleave(c[:, 0], c[:, 1]))
        out += _encode_tree(_level_patterns(keys, depth), n_r, n_b, depth)
    return bytes(out)


def decode_contacts(blob: bytes) -> tuple[NDArray[np.int64], tuple[int, int]]:
    """Inverse of :func:`encode_contacts`: ((N, 2) int64 cells sorted by range then beam, (nRanges, nBeams)).
    Raises ``FrameError`` on any malformed, truncated or inconsistent blob."""
    blob = bytes(blob)
    if not blob:
        raise FrameError("contacts blob: empty")
    if blob[0] != FORMAT_VERSION:
        raise FrameError(f"contacts blob: unknown format version {blob[0]} (expected {FORMAT_VERSION})")
    n_r, pos = _get_varint(blob, 1, "nRanges")
    n_b, pos = _get_varint(blob, pos, "nBeams")
    n_cells, pos = _get_varint(blob, pos, "contact count")
    shape = _check_shape((n_r, n_b))
    total = n_r * n_b
    if n_cells > min(total, MAX_CONTACTS):
        raise FrameError(f"contacts blob: {n_cells} contacts declared for a {n_r}x{n_b} image (limit {min(total, MAX_CONTACTS)})")
    if n_cells in (0, total):
        if pos != len(blob):
            raise FrameError(f"contacts blob: {len(blob) - pos} unexpected bytes after an empty/full header")
        if n_cells == 0:
            return np.zeros((0, 2), np.int64), shape
        rr, bb = np.divmod(np.arange(total, dtype=np.int64), n_b)
        return np.stack([rr, bb], axis=1), shape
    rows, cols = _decode_tree(blob[pos:], n_r, n_b, _depth(n_r, n_b), n_cells)
    cells = np.array([rows, cols], dtype=np.int64).T
    return cells[np.lexsort((cells[:, 1], cells[:, 0]))], shape


def rectangles(cells: NDArray, shape: tuple[int, int]) -> NDArray[np.int64]:
    """The paper's decomposition: disjoint axis-aligned rectangles (r0, b0, r1, b1), corners inclusive,
    covering exactly the contact cells. Greedy: maximal runs along each range line, then runs with the same
    beam span on consecutive range lines are stacked. A single cell is the rectangle (r, b, r, b)."""
    c = _canonical_cells(cells, _check_shape(shape))
    if len(c) == 0:
        return np.zeros((0, 4), np.int64)
    new_run = np.ones(len(c), bool)
    new_run[1:] = (c[1:, 0] != c[:-1, 0]) | (c[1:, 1] != c[:-1, 1] + 1)
    starts = np.flatnonzero(new_run)
    ends = np.r_[starts[1:], len(c)] - 1
    r, b0, b1 = c[starts, 0], c[starts, 1], c[ends, 1]
    order = np.lexsort((r, b1, b0))
    r, b0, b1 = r[order], b0[order], b1[order]
    new_rect = np.ones(len(r), bool)
    new_rect[1:] = (b0[1:] != b0[:-1]) | (b1[1:] != b1[:-1]) | (r[1:] != r[:-1] + 1)
    s = np.flatnonzero(new_rect)
    e = np.r_[s[1:], len(r)] - 1
    rect = np.stack([r[s], b0[s], r[e], b1[s]], axis=1)
    return rect[np.lexsort((rect[:, 1], rect[:, 0]))]
