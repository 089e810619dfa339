"""Contact compression: exact round trips, malformed blobs, the paper's rectangles, sizes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import protocol.contacts as codec
from benchmarks.sonar_images import ALONG_BEAMS, real_ping_image, synthetic_ping
from onboard_auv.cfar import cfar_detect, contacts
from protocol.contacts import FORMAT_VERSION, MAX_SIDE, decode_contacts, encode_contacts
from protocol.errors import FrameError
from tools.message_sizes import rectangles, size_table

REAL_PING = Path(__file__).parent / "data" / "real" / "oculus_one_ping_8bit.raw"
V = FORMAT_VERSION


def canonical(cells: np.ndarray) -> np.ndarray:
    return np.unique(np.asarray(cells, np.int64).reshape(-1, 2), axis=0)


def roundtrip(cells: np.ndarray, shape: tuple[int, int]) -> bytes:
    blob = encode_contacts(cells, shape)
    back, back_shape = decode_contacts(blob)
    assert back_shape == shape
    assert back.dtype == np.int64 and back.shape[1] == 2
    np.testing.assert_array_equal(back, canonical(cells))
    return blob


@st.composite
def contact_sets(draw: st.DrawFn) -> tuple[np.ndarray, tuple[int, int]]:
    shape = (draw(st.integers(1, 160)), draw(st.integers(1, 160)))
    density = draw(st.sampled_from([0.0, 0.001, 0.01, 0.1, 0.5, 0.9, 0.99, 1.0]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    mask = rng.random(shape) < density
    if draw(st.booleans()):  # clustered: grow the mask into blobs
        mask |= np.roll(mask, 1, 0) | np.roll(mask, 1, 1)
    return contacts(mask), shape


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(contact_sets())
def test_roundtrip_is_exact_for_random_sparse_and_dense_sets(case: tuple[np.ndarray, tuple[int, int]]) -> None:
    roundtrip(*case)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, MAX_SIDE),
    st.integers(1, MAX_SIDE),
    st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.floats(0, 1, exclude_max=True)), max_size=60),
)
def test_roundtrip_on_large_shapes_up_to_the_maximum(n_r: int, n_b: int, frac: list[tuple[float, float]]) -> None:
    cells = np.array([(int(a * n_r), int(b * n_b)) for a, b in frac], np.int64).reshape(-1, 2)
    roundtrip(cells, (n_r, n_b))


@pytest.mark.parametrize(
    ("cells", "shape"),
    [
        (np.zeros((0, 2), np.int64), (1, 1)),
        (np.zeros((0, 2), np.int64), (MAX_SIDE, MAX_SIDE)),
        (np.array([[0, 0]]), (1, 1)),
        (np.array([[0, 0]]), (MAX_SIDE, MAX_SIDE)),
        (np.array([[MAX_SIDE - 1, MAX_SIDE - 1]]), (MAX_SIDE, MAX_SIDE)),
        (np.array([[0, 0], [MAX_SIDE - 1, 0], [0, MAX_SIDE - 1], [MAX_SIDE - 1, MAX_SIDE - 1]]), (MAX_SIDE, MAX_SIDE)),
        (np.array([[700, 255]]), (703, 256)),
        (np.argwhere(np.ones((37, 19), bool)), (37, 19)),  # full image
        (np.argwhere(np.ones((37, 19), bool))[1:], (37, 19)),  # all but one cell
        (np.argwhere(np.ones((1, 300), bool)), (1, 300)),
        (np.argwhere(np.ones((300, 1), bool))[::2], (300, 1)),
    ],
)
def test_roundtrip_edge_cases(cells: np.ndarray, shape: tuple[int, int]) -> None:
    roundtrip(cells, shape)


def test_unsorted_duplicated_input_decodes_to_the_sorted_set() -> None:
    cells = np.array([[5, 3], [0, 9], [5, 3], [2, 2], [0, 9]], np.int32)
    back, _ = decode_contacts(encode_contacts(cells, (10, 10)))
    np.testing.assert_array_equal(back, [[0, 9], [2, 2], [5, 3]])


@pytest.mark.parametrize(
    ("cells", "shape"),
    [
        (np.array([[10, 0]]), (10, 10)),
        (np.array([[0, -1]]), (10, 10)),
        (np.array([[0, 0]]), (0, 10)),
        (np.array([[0, 0]]), (10, MAX_SIDE + 1)),
        (np.array([[0.5, 1.0]]), (10, 10)),
        (np.array([1, 2, 3]), (10, 10)),
    ],
)
def test_encoder_rejects_bad_input(cells: np.ndarray, shape: tuple[int, int]) -> None:
    with pytest.raises(FrameError):
        encode_contacts(cells, shape)


def _real_blob() -> bytes:
    img = real_ping_image(REAL_PING)
    return encode_contacts(contacts(cfar_detect(img, ALONG_BEAMS)), img.shape)


def test_every_truncation_and_any_trailing_byte_is_rejected() -> None:
    blobs = [
        _real_blob(),
        encode_contacts(np.zeros((0, 2), np.int64), (703, 256)),
        encode_contacts(np.argwhere(np.ones((5, 4), bool)), (5, 4)),
    ]
    for blob in blobs:
        for cut in range(len(blob)):
            with pytest.raises(FrameError):
                decode_contacts(blob[:cut])
        with pytest.raises(FrameError):
            decode_contacts(blob + b"\x00")


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(contact_sets())
def test_no_blob_is_a_truncation_of_another(case: tuple[np.ndarray, tuple[int, int]]) -> None:
    blob = roundtrip(*case)
    for cut in range(max(0, len(blob) - 12), len(blob)):  # the last bytes: payload truncations (and headers')
        with pytest.raises(FrameError):
            decode_contacts(blob[:cut])


def test_the_sparse_neighbour_lookup_of_huge_images_codes_the_same_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    blob = _real_blob()
    monkeypatch.setattr(codec, "_DENSE_LIMIT", 0)  # force the binary-search path used beyond 2 M grid cells
    assert _real_blob() == blob
    assert len(decode_contacts(blob)[0]) == 838


def _decodes_or_frame_error(blob: bytes) -> None:
    try:
        cells, (n_r, n_b) = decode_contacts(blob)
    except FrameError:
        return
    assert cells.ndim == 2 and cells.shape[1] == 2
    if len(cells):
        assert cells.min() >= 0 and cells[:, 0].max() < n_r and cells[:, 1].max() < n_b
        np.testing.assert_array_equal(cells, canonical(cells))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_corrupted_blobs_raise_frame_error_or_decode_to_a_valid_set(data: st.DataObject) -> None:
    blob = bytearray(_REAL_BLOB)
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(blob) - 1))
        blob[pos] ^= 1 << data.draw(st.integers(0, 7))
    _decodes_or_frame_error(bytes(blob))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64))
def test_random_bytes_never_raise_anything_but_frame_error(tail: bytes) -> None:
    _decodes_or_frame_error(bytes([FORMAT_VERSION]) + tail)
    _decodes_or_frame_error(tail)


_REAL_BLOB = _real_blob()


@pytest.mark.parametrize(
    ("header", "why"),
    [
        (bytes([V + 1, 10, 10, 0]), "version"),
        (bytes([V, 10, 10, 101]), "more contacts than cells"),
        (bytes([V, 0, 10, 0]), "zero ranges"),
        (bytes([V, 0xFF, 0xFF, 0x04, 1, 0]), "nRanges above 65535"),
        (bytes([V, 0xFF, 0xFF, 0x03, 0xFF, 0xFF, 0x03, 0x80, 0x80, 0x80, 0x08]), "huge count, no payload"),
        (bytes([V, 0xFF, 0xFF, 0x03, 0xFF, 0xFF, 0x03, 0x80, 0x80, 0x80, 0x80, 0x01]), "count above the limit"),
        (b"", "empty"),
        (bytes([V, 0xE8, 0x07, 0xE8, 0x07, 0xBF, 0x84, 0x3D]) + bytes(10), "999999 contacts in a 10-byte payload"),
    ],
)
def test_forged_headers_are_rejected(header: bytes, why: str) -> None:
    with pytest.raises(FrameError):
        decode_contacts(header)


@settings(max_examples=40, deadline=None)
@given(contact_sets())
def test_rectangles_cover_exactly_the_contacts(case: tuple[np.ndarray, tuple[int, int]]) -> None:
    cells, shape = case
    rect = rectangles(cells, shape)
    cover = np.zeros(shape, np.int64)
    for r0, b0, r1, b1 in rect:
        assert r0 <= r1 and b0 <= b1
        cover[r0 : r1 + 1, b0 : b1 + 1] += 1
    assert cover.max(initial=0) <= 1  # disjoint
    np.testing.assert_array_equal(contacts(cover > 0), canonical(cells))


def test_rectangles_merge_a_block_into_one() -> None:
    cells = np.argwhere(np.pad(np.ones((3, 4), bool), ((2, 1), (5, 0))))
    np.testing.assert_array_equal(rectangles(cells, (6, 9)), [[2, 5, 4, 8]])


def test_encoded_size_is_far_below_int32_pairs_and_the_paper_rectangles() -> None:
    rng = np.random.default_rng(2026)
    images = [real_ping_image(REAL_PING)] + [synthetic_ping(rng) for _ in range(3)]
    for img in images:
        cells = contacts(cfar_detect(img, ALONG_BEAMS))
        sizes = size_table(img, cells)
        assert sizes["contacts"] == len(cells) > 100
        assert sizes["encoded"] < 0.12 * sizes["int32_pairs"]
        assert sizes["encoded"] < 0.2 * sizes["rectangles_int32"]
        assert sizes["encoded"] < 0.9 * sizes["rectangles_exp_golomb"]  # the README's size claims
        assert sizes["encoded"] < min(sizes["zlib"], sizes["lzma"], sizes["bz2"]) / 1.4
        assert sizes["rectangles_int32"] < sizes["int32_pairs"] < sizes["raw_image"]
        assert sizes["jpeg"] < sizes["raw_image"]
