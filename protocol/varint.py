"""Unsigned LEB128 varints (7 bits a byte, least significant first, high bit = more) and zigzag signed mapping,
as the keyframe message and the contact blob use them."""

from __future__ import annotations

from protocol.errors import FrameError


def put_varint(out: bytearray, value: int) -> None:
    """Append ``value`` (>= 0) as an unsigned LEB128 varint."""
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)


def get_varint(buf: bytes, pos: int, what: str, max_bytes: int = 5) -> tuple[int, int]:
    """(value, position after it) of the varint at ``pos``; :class:`FrameError` naming ``what`` when it is
    truncated or longer than ``max_bytes``."""
    value, shift = 0, 0
    for i in range(pos, min(len(buf), pos + max_bytes)):
        byte = buf[i]
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, i + 1
        shift += 7
    raise FrameError(f"truncated or overlong varint for {what} at byte {pos}")


def zigzag(value: int) -> int:
    """Signed -> unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ..."""
    return 2 * value if value >= 0 else -2 * value - 1


def unzigzag(value: int) -> int:
    """Inverse of :func:`zigzag`."""
    return (value >> 1) ^ -(value & 1)
