"""The size-comparison coders: Exp-Golomb, the rectangles' code, the general-purpose compressor inputs."""

from __future__ import annotations

import bz2
import lzma
import zlib

import numpy as np
import pytest

from protocol.errors import FrameError
from tools.message_sizes import (
    cell_inputs,
    compressed_bits,
    decode_rectangle_code,
    exp_golomb_bits,
    exp_golomb_decode,
    exp_golomb_encode,
    rectangle_code,
    rectangle_code_bits,
    rectangle_fields,
    rectangles,
)


@pytest.mark.parametrize(
    ("order", "values", "bits"),
    [(0, [0, 1, 2, 3, 6], "10100110010000111"), (1, [0, 1, 2, 5], "101101000111"), (3, [0, 9], "1000010001")],
)
def test_exp_golomb_codes_by_hand(order: int, values: list[int], bits: str) -> None:
    assert exp_golomb_encode(values, order) == bits
    assert exp_golomb_bits(np.array(values), order) == len(bits)
    assert exp_golomb_decode(bits, order, len(values)) == (values, len(bits))


def test_exp_golomb_decode_rejects_truncation() -> None:
    with pytest.raises(FrameError):
        exp_golomb_decode("0010", 0, 1)


def test_rectangle_fields_by_hand() -> None:
    rect = np.array([[0, 2, 0, 3], [0, 7, 1, 7], [3, 1, 5, 4]])
    # first: row step 0, gap after the virtual end -1 is b0 = 2; second: same line, gap 7 - 3 - 1 = 3, height 2
    np.testing.assert_array_equal(rectangle_fields(rect), [[0, 2, 0, 1], [0, 3, 1, 0], [3, 1, 2, 3]])


@pytest.mark.parametrize("density", [0.0, 0.002, 0.05, 0.3, 0.95])
def test_rectangle_code_round_trips_and_its_length_is_computed_exactly(density: float) -> None:
    rng = np.random.default_rng(int(density * 1000))
    shape = (97, 61)
    mask = rng.random(shape) < density
    mask[40:50, 10:30] = density > 0  # a block, so some rectangles are large
    rect = rectangles(np.argwhere(mask), shape)
    bits = rectangle_code(rect)
    assert len(bits) == rectangle_code_bits(rect)
    np.testing.assert_array_equal(decode_rectangle_code(bits), rect)
    with pytest.raises(FrameError):
        decode_rectangle_code(bits + "1")
    with pytest.raises(FrameError):
        decode_rectangle_code(bits[:-1] if len(rect) else bits[:5])


def test_compressor_inputs_hold_exactly_the_cells() -> None:
    rng = np.random.default_rng(3)
    shape = (50, 37)
    cells = np.unique(rng.integers(0, [50, 37], size=(200, 2)), axis=0)
    inputs = cell_inputs(cells[::-1], shape)  # order does not matter
    mask = np.unpackbits(np.frombuffer(inputs["mask"], np.uint8))[: shape[0] * shape[1]].reshape(shape)
    np.testing.assert_array_equal(np.argwhere(mask), cells)
    np.testing.assert_array_equal(np.frombuffer(inputs["pairs"], ">u2").reshape(-1, 2), cells)
    np.testing.assert_array_equal(np.cumsum(np.frombuffer(inputs["gaps"], "<u4")) - 1, cells[:, 0] * shape[1] + cells[:, 1])
    sizes = compressed_bits(cells, shape)
    assert sizes["zlib_mask"] == 8 * len(zlib.compress(inputs["mask"], 9))
    assert sizes["bz2_pairs"] == 8 * len(bz2.compress(inputs["pairs"], 9))
    assert sizes["lzma"] == min(8 * len(lzma.compress(inputs[k], preset=9 | lzma.PRESET_EXTREME)) for k in inputs)
