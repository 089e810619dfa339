"""Erasure coding across a message's fragments: Reed-Solomon over GF(2^8) (``reedsolo``), column by column.

A message of ``k`` equal-size data blocks gets ``m`` parity blocks; byte ``j`` of every block forms one systematic
RS(k + m, k) codeword, so any ``k`` of the ``k + m`` blocks rebuild the data. The AUV never hears back, so this is
how a message survives frame loss without retransmission: at the same bandwidth it beats repetition by far
(with 37 % of frames lost, a 5-fragment message arrives 88 % of the time with 5 parity frames, 48 % sent twice).
"""

from __future__ import annotations

import math
from functools import cache

from reedsolo import ReedSolomonError, RSCodec

from protocol.errors import FrameError

MAX_BLOCKS = 255  # codeword length limit of GF(2^8)


def parity_count(k: int, ratio: float) -> int:
    """Parity blocks for ``k`` data blocks at ``ratio`` parity per data block (rounded up; 0 when ratio is 0)."""
    return math.ceil(k * ratio - 1e-9) if ratio > 0 else 0


@cache
def _codec(m: int) -> RSCodec:
    return RSCodec(m, nsize=MAX_BLOCKS)


def encode_parity(blocks: list[bytes], m: int) -> list[bytes]:
    """``m`` parity blocks for equal-size data ``blocks`` (``len(blocks) + m <= 255``)."""
    k = len(blocks)
    if m == 0:
        return []
    if k == 0 or k + m > MAX_BLOCKS or len({len(b) for b in blocks}) != 1:
        raise FrameError(f"erasure code: {k} data blocks of sizes {sorted({len(b) for b in blocks})} + {m} parity")
    rs = _codec(m)
    columns = [rs.encode(bytes(col))[k:] for col in zip(*blocks, strict=True)]
    return [bytes(col[i] for col in columns) for i in range(m)]


def recover(blocks: dict[int, bytes], k: int, m: int) -> list[bytes]:
    """The ``k`` data blocks from any ``k`` of the ``k + m`` (indices: data 0..k-1, then parity k..k+m-1)."""
    if all(i in blocks for i in range(k)):
        return [blocks[i] for i in range(k)]
    have = sorted(i for i in blocks if 0 <= i < k + m)
    if len(have) < k:
        raise FrameError(f"erasure code: {len(have)} of {k + m} blocks, need {k}")
    size = len(blocks[have[0]])
    if any(len(blocks[i]) != size for i in have):
        raise FrameError("erasure code: blocks of different sizes")
    missing = [i for i in range(k + m) if i not in blocks]
    rs = _codec(m)
    data = [bytearray(size) for _ in range(k)]
    for j in range(size):
        word = bytearray(blocks[i][j] if i in blocks else 0 for i in range(k + m))
        try:
            msg, _, _ = rs.decode(word, erase_pos=missing, only_erasures=True)
        except ReedSolomonError as e:
            raise FrameError(f"erasure code: column {j} does not decode ({e})") from e
        for i in range(k):
            data[i][j] = msg[i]
    return [bytes(d) for d in data]
