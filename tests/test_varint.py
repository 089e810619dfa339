"""The one varint codec: LEB128 round trips, its bounds, zigzag."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.errors import FrameError
from protocol.varint import get_varint, put_varint, unzigzag, zigzag


@given(st.integers(0, 2**35 - 1))
def test_round_trip_within_five_bytes(value: int) -> None:
    out = bytearray(b"\x07")
    put_varint(out, value)
    assert get_varint(bytes(out) + b"\xff", 1, "x") == (value, len(out))


def test_known_encodings_and_errors() -> None:
    out = bytearray()
    for v in (0, 127, 128, 300):
        put_varint(out, v)
    assert bytes(out) == b"\x00\x7f\x80\x01\xac\x02"
    with pytest.raises(FrameError, match="varint for count at byte 0"):
        get_varint(b"\x80\x80", 0, "count")  # truncated
    with pytest.raises(FrameError, match="varint for count"):
        get_varint(b"\x80\x80\x80\x01", 0, "count", max_bytes=3)  # longer than allowed


@given(st.integers(-(2**31), 2**31))
def test_zigzag_is_a_bijection_onto_the_naturals(v: int) -> None:
    z = zigzag(v)
    assert z >= 0 and unzigzag(z) == v
    assert [zigzag(x) for x in (0, -1, 1, -2, 2)] == [0, 1, 2, 3, 4]
