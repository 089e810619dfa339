"""The contact blob format is frozen: small deterministic inputs encode to exactly these bytes."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.contacts import decode_contacts, encode_contacts


def _block(r0: int, r1: int, b0: int, b1: int) -> np.ndarray:
    return np.stack(np.meshgrid(np.arange(r0, r1), np.arange(b0, b1), indexing="ij"), -1).reshape(-1, 2)


GOLDEN = [
    ("one cell of a 1 x 1 image", np.array([[0, 0]]), (1, 1), "02010101"),
    ("three cells of 5 x 7", np.array([[0, 1], [2, 3], [4, 6]]), (5, 7), "020507039921"),
    ("diagonal of 16 x 16", np.stack([np.arange(16)] * 2, 1), (16, 16), "0210101099b9d535"),
    (
        "a 4 x 6 block and a line in 30 x 20",
        np.concatenate([_block(10, 14, 3, 9), np.stack([np.full(20, 25), np.arange(20)], 1)]),
        (30, 20),
        "021e142cb337d3bbdff4fc515b95c9046bedc7",
    ),
    ("every third cell of 9 x 9", np.stack(np.divmod(np.arange(0, 81, 3), 9), 1), (9, 9), "0209091baffd7a922d0b77"),
    ("two far cells of 3 x 65535", np.array([[0, 0], [2, 65534]]), (3, 65535), "0203ffff0302e44444444444440400"),
]


@pytest.mark.parametrize(("cells", "shape", "blob"), [g[1:] for g in GOLDEN], ids=[g[0] for g in GOLDEN])
def test_encoding_is_byte_exact(cells: np.ndarray, shape: tuple[int, int], blob: str) -> None:
    assert encode_contacts(cells, shape).hex() == blob
    decoded, decoded_shape = decode_contacts(bytes.fromhex(blob))
    assert decoded_shape == shape
    assert np.array_equal(decoded, cells[np.lexsort((cells[:, 1], cells[:, 0]))])
