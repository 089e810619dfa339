"""Strictly lossless compression of sonar contact cells for the acoustic modem.

Blob layout (all integers unsigned LEB128 varints)::

    version (1 byte) | nRanges | nBeams | N (contact count) | payload

``N == 0`` and ``N == nRanges * nBeams`` (the full image) have no payload. Otherwise the payload is an
arithmetic code of the contacts' *occupancy quadtree*: the image is padded to a 2^D x 2^D square and, level by
level from the root, every occupied node codes which of its 4 children (range-major: (0,0) (0,1) (1,0) (1,1))
hold a contact. Children wholly outside the declared shape are not coded (they are empty), nor is the last
possible child of a node whose other children were all empty (it must be occupied). Each child bit is coded
with P(0) estimated (Krichevsky-Trofimov, 12-bit, clipped to [16, 4080]/4096) from the earlier bits of its
context: (level, child index, occupied siblings so far, and which parent-level neighbours on the child's side -
vertical, horizontal, diagonal - are occupied).

The coder is exact within chunks of 20 coded bits and a range coder between them: at each chunk start the range
is renormalised by whole bytes to >= 2^264 and truncated to a multiple of 4096^20, so every split
``(range >> 12) * P(0)`` inside the chunk is exact (the truncation costs < 2^-24 of a bit per chunk). A chunk's
sub-interval is then a pure function of its bits and probabilities (groups of 5 bits exact in an int64, 4 groups
nested), which the compiled encoder (``contacts_kernel.range_code``) computes in multi-limb integers.
The code is the shortest byte string (at most 33 bytes short of the renormalised length, the decoder reading
zeros past the end) all of whose continuations lie in the final interval, the smallest such; these codes are
prefix-free. The decoder recomputes the code from the interval it decoded and rejects any blob that is not
exactly the encoding of what it decodes to, so any truncation of a blob, or a blob with a byte appended, is
rejected.

Why a quadtree rather than the paper's rectangles: on CFAR output (speckled arcs and blobs) greedy maximal
rectangles are mostly 1-3 cells; their sorted corners and sizes, delta- and Exp-Golomb-coded, cost 13 % (the
real ping in the tests) to 56-110 % (synthetic pings) more than this occupancy tree of the cells, which captures
the same 2-D clustering hierarchically; zlib / lzma / bz2 of the bit-packed mask or the cell list cost 44-106 %
more (``python -m benchmarks.bench_message_size``; the coders are in ``tools.message_sizes``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol import contacts_kernel as kernel
from protocol.errors import FrameError
from protocol.varint import get_varint as _get_varint
from protocol.varint import put_varint as _put_varint

FORMAT_VERSION = 2
MAX_SIDE = 65535
MAX_CONTACTS = 1 << 24  # decoder refuses more cells than this (16.7 M; 256 MB as int64 pairs)

_PROB_BITS, _PROB_ONE, _P_MIN = kernel.PROB_BITS, kernel.PROB_ONE, kernel.P_MIN
_CTX_PER_LEVEL = kernel.CTX_PER_LEVEL
_CHUNK, _CHUNK_SHIFT = kernel.CHUNK, kernel.CHUNK_SHIFT  # coded bits per exact chunk; its scale 2^-240
_RANGE_BITS, _WINDOW_BITS = kernel.RANGE_BITS, kernel.WINDOW_BITS  # range >= 2^264 at chunk starts; low register
_RANGE_MIN = 1 << _RANGE_BITS
_MAX_PAD = (_RANGE_BITS + 7) // 8  # zero bytes the decoder may read past the payload (the range is < 2^272)
# Every coded bit narrows the range by >= 4096/4080 (P_MIN), so a byte read carries <= ~1417 bits; every occupied
# node codes >= 1 bit and has <= 4 children, and the decoder reads < L + _MAX_PAD bytes of an L-byte payload: it
# holds < 5668 (L + _MAX_PAD) cells. Rejecting more bounds decoding time by the blob length before any work.
_MAX_CELLS_PER_BYTE = 8192


# ------------------------------------------------------------------------------------------ validation
def _check_shape(shape: tuple[int, int]) -> tuple[int, int]:
    if len(shape) != 2:
        raise FrameError(f"contacts: shape must be (nRanges, nBeams), got {shape!r}")
    n_r, n_b = int(shape[0]), int(shape[1])
    if not (1 <= n_r <= MAX_SIDE and 1 <= n_b <= MAX_SIDE):
        raise FrameError(f"contacts: shape {n_r}x{n_b} outside 1..{MAX_SIDE} per side")
    return n_r, n_b


def canonical_cells(cells: NDArray[Any], shape: tuple[int, int]) -> NDArray[np.int64]:
    """The set of contact cells as sorted unique (range, beam) int64 rows, checked to lie inside ``shape`` =
    (nRanges, nBeams): what a blob carries. ``FrameError`` on a bad shape or a cell outside it."""
    shape = _check_shape(shape)
    c = np.asarray(cells)
    if c.size == 0:
        return np.zeros((0, 2), np.int64)
    if c.ndim != 2 or c.shape[1] != 2 or not np.issubdtype(c.dtype, np.integer):
        raise FrameError(f"contacts: cells must be an (N, 2) integer array, got {c.dtype} {c.shape}")
    ci = c.astype(np.int64, copy=False)
    if ci.min() < 0 or ci[:, 0].max() >= shape[0] or ci[:, 1].max() >= shape[1]:
        raise FrameError(f"contacts: a cell lies outside the {shape[0]}x{shape[1]} image")
    linear = ci[:, 0] * shape[1] + ci[:, 1]
    if np.all(linear[1:] > linear[:-1]):  # already sorted and unique, as CFAR output is
        return ci
    linear = np.unique(linear)
    return np.stack([linear // shape[1], linear % shape[1]], axis=1)


# ---------------------------------------------------------------------------------------- morton order
_SPREAD = np.zeros(256, np.int64)  # byte -> its bits at the even positions of 16 bits
for _i in range(8):
    _SPREAD |= ((np.arange(256) >> _i) & 1) << (2 * _i)


def _interleave(r: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    """Z-order key: bit i of r goes to bit 2i+1, bit i of b to bit 2i (child index = 2*r_bit + b_bit)."""
    key: NDArray[np.int64] = (_SPREAD[r & 0xFF] << 1 | _SPREAD[b & 0xFF]) | (_SPREAD[r >> 8] << 17 | _SPREAD[b >> 8] << 16)
    return key


def _depth(n_r: int, n_b: int) -> int:
    return max(n_r - 1, n_b - 1).bit_length()


# ------------------------------------------------------------------------------------------ the model
_DENSE_LIMIT = 1 << 21  # occupancy grids up to this many cells (all levels) are looked up directly


def _level_layout(
    pr: NDArray[np.int64], pb: NDArray[np.int64], level: NDArray[np.int64] | int, n_r: int, n_b: int
) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64]]:
    """For occupied parents (pr, pb) of children at ``level`` (one level, or one per parent): which of their
    4 children lie inside the image, each child's context before the sibling count, and each parent's last
    valid child (``protocol.contacts_kernel.level_layout``).

    Context = (level, child index, occupied parent-level neighbours on the child's side: vertical,
    horizontal, diagonal). The parents of a level are all known before its children are coded."""
    levels = np.ascontiguousarray(np.broadcast_to(np.asarray(level, np.int64), pr.shape))
    pr, pb = np.ascontiguousarray(pr, np.int64), np.ascontiguousarray(pb, np.int64)
    return kernel.level_layout(pr, pb, levels, n_r, n_b, _depth(n_r, n_b), _DENSE_LIMIT)


def _decisions(cells: NDArray[np.int64], depth: int, n_r: int, n_b: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Every coded child bit of the quadtree in decoding order (root level first), with its context."""
    keys = _interleave(cells[:, 0], cells[:, 1])
    order = np.argsort(keys)
    r, b = np.ascontiguousarray(cells[order, 0]), np.ascontiguousarray(cells[order, 1])
    return kernel.decisions(keys[order], r, b, depth, n_r, n_b, _DENSE_LIMIT)


# ------------------------------------------------------------------------------------------- the coder
def _canonical_code(low: int, rng: int, n_bytes: int) -> bytes:
    """The code of the final interval [low, low + rng) (scale 256^-n_bytes): the fewest bytes, and no fewer than
    n_bytes - _MAX_PAD, whose whole span (every continuation) lies in the interval; of those, the smallest value.
    Spans inside disjoint intervals are disjoint, so the codes are prefix-free: no code is a truncation of another."""

    def fits(b: int) -> bool:
        shift = 8 * (n_bytes - b)
        return ((-(-low >> shift)) + 1) << shift <= low + rng

    b = n_bytes - max(0, (rng.bit_length() - 2) // 8)  # 2 * 256^(n_bytes - b) <= rng: always holds a span
    while b > max(0, n_bytes - _MAX_PAD) and fits(b - 1):
        b -= 1
    return (-(-low >> (8 * (n_bytes - b)))).to_bytes(b, "big")


def _encode_bits(bits: NDArray[np.int64], ctxs: NDArray[np.int64]) -> bytes:
    """Arithmetic-code the bits, each with P(0) from the counts of earlier bits in the same context: exact chunks of
    _CHUNK bits, the range renormalised by whole bytes to >= 2^_RANGE_BITS and truncated to a multiple of
    4096^_CHUNK between them (``kernel.range_code``), then the canonical code of the final interval."""
    p0 = kernel.adaptive_p_zero(bits, ctxs, int(ctxs.max()) + 1 if len(ctxs) else 1)
    out, low, rng = kernel.range_code(bits, p0)
    code_low = int.from_bytes(out.tobytes(), "big") << _WINDOW_BITS | int.from_bytes(low.tobytes(), "little")
    return _canonical_code(code_low, int.from_bytes(rng.tobytes(), "little"), len(out))


def _decode_tree(payload: bytes, n_r: int, n_b: int, depth: int, n_cells: int) -> tuple[list[int], list[int]]:
    limit = len(payload) + _MAX_PAD
    pos, code, rng, left = 0, 0, 1, 0
    n0 = [0] * (depth * _CTX_PER_LEVEL)
    n1 = [0] * (depth * _CTX_PER_LEVEL)
    nodes_r, nodes_b = [0], [0]
    for level in range(depth - 1, -1, -1):
        valid, ctx, last = _level_layout(np.array(nodes_r, np.int64), np.array(nodes_b, np.int64), level, n_r, n_b)
        next_r: list[int] = []
        next_b: list[int] = []
        for pr, pb, v, cx, lst in zip(nodes_r, nodes_b, valid.tolist(), ctx.tolist(), last.tolist()):
            ones = 0
            for child in range(4):
                if not v[child]:
                    continue
                if child == lst and ones == 0:
                    bit = 1
                else:
                    if not left:  # a chunk starts: renormalise, truncate
                        if rng < _RANGE_MIN:
                            s = (_RANGE_BITS + 8 - rng.bit_length()) >> 3
                            if pos + s > limit:
                                raise FrameError("contacts blob: payload truncated (range coder ran out of bytes)")
                            code = (code << 8 * s) | int.from_bytes(payload[pos : pos + s].ljust(s, b"\0"), "big")
                            rng <<= 8 * s
                            pos += s
                        rng = (rng >> _CHUNK_SHIFT) << _CHUNK_SHIFT
                        if code >= rng:
                            raise FrameError("contacts blob: payload is not a valid range code")
                        left = _CHUNK
                    left -= 1
                    c = cx[child] + 8 * ones
                    z, o = n0[c], n1[c]
                    p = ((2 * z + 1) << _PROB_BITS) // (2 * (z + o) + 2)  # as kernel.adaptive_p_zero
                    p = min(max(p, _P_MIN), _PROB_ONE - _P_MIN)
                    bound = (rng >> _PROB_BITS) * p
                    if code < bound:
                        rng = bound
                        n0[c] = z + 1
                        bit = 0
                    else:
                        code -= bound
                        rng -= bound
                        n1[c] = o + 1
                        bit = 1
                if bit:
                    ones += 1
                    next_r.append(2 * pr + (child >> 1))
                    next_b.append(2 * pb + (child & 1))
            if len(next_r) > n_cells:
                raise FrameError(f"contacts blob: quadtree holds more nodes than the declared {n_cells} contacts")
        nodes_r, nodes_b = next_r, next_b
    if pos < len(payload):
        raise FrameError(f"contacts blob: {len(payload) - pos} unexpected trailing bytes after the payload")
    if len(nodes_r) != n_cells:
        raise FrameError(f"contacts blob: decoded {len(nodes_r)} contacts, header declares {n_cells}")
    low = int.from_bytes(payload.ljust(pos, b"\0"), "big") - code
    if _canonical_code(low, rng, pos) != payload:
        raise FrameError("contacts blob: payload is not the encoding of what it decodes to (truncated or altered)")
    return nodes_r, nodes_b


# ----------------------------------------------------------------------------------------- public API
def encode_contacts(cells: NDArray[Any], shape: tuple[int, int]) -> bytes:
    """Losslessly encode the set of contact cells ((N, 2) ints: range index, beam index) of an image of
    ``shape`` = (nRanges, nBeams). Order and duplicates are not kept: the set is."""
    n_r, n_b = _check_shape(shape)
    c = canonical_cells(cells, (n_r, n_b))
    if len(c) > MAX_CONTACTS:
        raise FrameError(f"contacts: {len(c)} cells exceed the {MAX_CONTACTS} a blob may carry")
    out = bytearray([FORMAT_VERSION])
    for value in (n_r, n_b, len(c)):
        _put_varint(out, value)
    if 0 < len(c) < n_r * n_b:
        depth = _depth(n_r, n_b)
        out += _encode_bits(*_decisions(c, depth, n_r, n_b))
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
    payload = blob[pos:]
    if n_cells > _MAX_CELLS_PER_BYTE * (len(payload) + _MAX_PAD):
        raise FrameError(f"contacts blob: {n_cells} contacts cannot fit in a {len(payload)}-byte payload")
    rows, cols = _decode_tree(payload, n_r, n_b, _depth(n_r, n_b), n_cells)
    cells = np.array([rows, cols], dtype=np.int64).T
    return cells[np.lexsort((cells[:, 1], cells[:, 0]))], shape


def warm_up() -> None:
    """Compile the coder's loops (numba; cached on disk after the first run) by coding a tiny blob: a pipeline
    calls this when it is built, so that its first keyframe does not stall a live sensor loop for the compile."""
    decode_contacts(encode_contacts(np.array([[0, 0], [1, 1], [2, 3]]), (4, 4)))
