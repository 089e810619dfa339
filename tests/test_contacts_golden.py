"""The contact blob format is frozen: deterministic inputs encode to exactly these bytes."""

from __future__ import annotations

import hashlib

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


# Larger inputs: hundreds to thousands of coded chunks, carries into bytes already out; SHA-256 of the blob as the
# exact (Python-integer) coder wrote it before the coder was compiled.
GOLDEN_DIGESTS = [
    (1, (703, 256), 0.01, 1909, "dc7b20ea38a92e79443a7064a65255b169322c54dcc95adec01074cd4a5cf2f9"),
    (2, (1000, 512), 0.02, 9112, "9d0fc5b16ab6867e1abca3dbfc5a22473fe5889d85019ca0bd82eb0489f1b81d"),
    (3, (300, 300), 0.5, 11323, "6dd931f0024cd601986da8381535dab2f0ce0d0fc00fb2af081991664433ee81"),
]


@pytest.mark.parametrize(("seed", "shape", "density", "n_bytes", "digest"), GOLDEN_DIGESTS)
def test_long_encodings_are_byte_exact(seed: int, shape: tuple[int, int], density: float, n_bytes: int, digest: str) -> None:
    cells = np.argwhere(np.random.default_rng(seed).random(shape) < density)
    blob = encode_contacts(cells, shape)
    assert len(blob) == n_bytes and hashlib.sha256(blob).hexdigest() == digest
    decoded, _ = decode_contacts(blob)
    assert np.array_equal(decoded, cells)  # argwhere's order is the decoder's: by range, then beam
