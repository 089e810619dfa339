"""Message sizes of one sonar keyframe under each representation, for the side-by-side size tables.

Evaluation only (the AUV sends :func:`protocol.contacts.encode_contacts`): the raw image, a JPEG, the CFAR
cells as int32 pairs, the paper's greedy rectangles (as int32 corners, and as the best entropy-free coding of
them we could write: sorted corners, delta + Exp-Golomb), and zlib / lzma / bz2 of the cell list and of the
bit-packed mask, against waterline's lossless quadtree code.
"""

from __future__ import annotations

import bz2
import lzma
import time
import zlib
from collections.abc import Callable, Iterable

import cv2
import numpy as np
from numpy.typing import NDArray

from onboard_auv.cfar import cfar_detect, contacts
from onboard_auv.config import CfarConfig
from protocol.contacts import canonical_cells, decode_contacts, encode_contacts
from protocol.errors import FrameError

JPEG_QUALITY = 90
EXP_GOLOMB_MAX_ORDER = 15  # each rectangle field is coded with the best order 0..15 (4 header bits per field)
RECT_FIELDS = ("row step", "beam step", "height - 1", "width - 1")
COMPRESSORS: dict[str, Callable[[bytes], bytes]] = {
    "zlib": lambda b: zlib.compress(b, 9),
    "lzma": lambda b: lzma.compress(b, preset=9 | lzma.PRESET_EXTREME),
    "bz2": lambda b: bz2.compress(b, 9),
}


# ------------------------------------------------------------------------------------- the paper's rectangles
def rectangles(cells: NDArray, shape: tuple[int, int]) -> NDArray[np.int64]:
    """The paper's decomposition: disjoint axis-aligned rectangles (r0, b0, r1, b1), corners inclusive,
    covering exactly the contact cells, sorted by (r0, b0). Greedy: maximal runs along each range line, then
    runs with the same beam span on consecutive range lines are stacked. A single cell is (r, b, r, b)."""
    c = canonical_cells(cells, shape)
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


def exp_golomb_bits(values: NDArray[np.int64], order: int) -> int:
    """Total length in bits of the order-``order`` Exp-Golomb codes of non-negative ``values``."""
    v = np.asarray(values, np.int64) + (1 << order)
    return int(np.sum(2 * np.floor(np.log2(v)).astype(np.int64) + 1 - order))


def exp_golomb_encode(values: Iterable[int], order: int) -> str:
    """Order-``order`` Exp-Golomb code of non-negative integers, as a string of '0' / '1'."""
    out = []
    for value in values:
        v = int(value) + (1 << order)
        out.append("0" * (v.bit_length() - 1 - order) + format(v, "b"))
    return "".join(out)


def exp_golomb_decode(bits: str, order: int, count: int, pos: int = 0) -> tuple[list[int], int]:
    """``count`` order-``order`` Exp-Golomb values read from ``bits`` at ``pos``; the values and the end position."""
    values = []
    for _ in range(count):
        zeros = 0
        while pos + zeros < len(bits) and bits[pos + zeros] == "0":
            zeros += 1
        width = zeros + order + 1
        if pos + zeros + width > len(bits):
            raise FrameError("Exp-Golomb code truncated")
        values.append(int(bits[pos + zeros : pos + zeros + width], 2) - (1 << order))
        pos += zeros + width
    return values, pos


def rectangle_fields(rect: NDArray[np.int64]) -> NDArray[np.int64]:
    """(N, 4) non-negative fields of rectangles sorted by (r0, b0): the range step from the previous
    rectangle's r0; the beam start, as the gap after the previous rectangle's end when on the same r0 line
    (disjoint, so >= 0; the first rectangle's previous end is -1) and absolute otherwise; height - 1; width - 1."""
    r0, b0, r1, b1 = rect.T
    row_step = np.diff(r0, prepend=0)
    prev_end = np.r_[-1, b1[:-1]]
    beam = np.where(row_step == 0, b0 - prev_end - 1, b0)
    return np.stack([row_step, beam, r1 - r0, b1 - b0], axis=1)


def _best_orders(fields: NDArray[np.int64]) -> list[int]:
    return [min(range(EXP_GOLOMB_MAX_ORDER + 1), key=lambda k: exp_golomb_bits(col, k)) for col in fields.T]


def rectangle_code(rect: NDArray[np.int64]) -> str:
    """The rectangles as one bit string: count (Exp-Golomb order 0), each field's Exp-Golomb order (4 bits
    each), then per rectangle its four :func:`rectangle_fields`, each field with its order. The image shape
    is not counted (both ends know it)."""
    fields = rectangle_fields(rect)
    orders = _best_orders(fields)
    head = exp_golomb_encode([len(rect)], 0) + "".join(format(k, "04b") for k in orders)
    return head + "".join(exp_golomb_encode([v], k) for row in fields.tolist() for v, k in zip(row, orders, strict=True))


def decode_rectangle_code(bits: str) -> NDArray[np.int64]:
    """Inverse of :func:`rectangle_code`."""
    (count,), pos = exp_golomb_decode(bits, 0, 1)
    if len(bits) < pos + 16:
        raise FrameError("rectangle code truncated in its header")
    orders = [int(bits[pos + 4 * j : pos + 4 * j + 4], 2) for j in range(4)]
    pos += 16
    rect = np.zeros((count, 4), np.int64)
    r0, b_end = 0, -1
    for i in range(count):
        step, pos = exp_golomb_decode(bits, orders[0], 1, pos)
        beam, pos = exp_golomb_decode(bits, orders[1], 1, pos)
        height, pos = exp_golomb_decode(bits, orders[2], 1, pos)
        width, pos = exp_golomb_decode(bits, orders[3], 1, pos)
        r0 += step[0]
        b0 = beam[0] if step[0] else b_end + 1 + beam[0]
        b_end = b0 + width[0]
        rect[i] = (r0, b0, r0 + height[0], b_end)
    if pos != len(bits):
        raise FrameError(f"rectangle code: {len(bits) - pos} bits after the last rectangle")
    return rect


def rectangle_code_bits(rect: NDArray[np.int64]) -> int:
    """Length of :func:`rectangle_code` in bits, computed without building it."""
    fields = rectangle_fields(rect)
    orders = _best_orders(fields)
    return exp_golomb_bits(np.array([len(rect)]), 0) + 16 + sum(exp_golomb_bits(fields[:, j], k) for j, k in enumerate(orders))


# ----------------------------------------------------------------------------------- general-purpose coders
def cell_inputs(cells: NDArray, shape: tuple[int, int]) -> dict[str, bytes]:
    """What a general-purpose compressor could be given for the cells: the bit-packed mask (range-major), the
    sorted (range, beam) pairs as big-endian uint16, and the gaps between sorted range-major cell indices as
    little-endian uint32."""
    c = canonical_cells(cells, shape)
    mask = np.zeros(shape, bool)
    mask[c[:, 0], c[:, 1]] = True
    linear = c[:, 0] * shape[1] + c[:, 1]
    return {
        "mask": np.packbits(mask.ravel()).tobytes(),
        "pairs": c.astype(">u2").tobytes(),
        "gaps": np.diff(linear, prepend=-1).astype("<u4").tobytes(),
    }


def compressed_bits(cells: NDArray, shape: tuple[int, int]) -> dict[str, int]:
    """Bits of each compressor on each of :func:`cell_inputs` (keys ``<compressor>_<input>``), and per
    compressor the best input (key ``<compressor>``)."""
    inputs = cell_inputs(cells, shape)
    out = {f"{name}_{what}": len(fn(data)) * 8 for name, fn in COMPRESSORS.items() for what, data in inputs.items()}
    out |= {name: min(out[f"{name}_{what}"] for what in inputs) for name in COMPRESSORS}
    return out


# ------------------------------------------------------------------------------------------------- tables
def size_table(image: NDArray, cells: NDArray) -> dict[str, int]:
    """Bits needed to send one ping as: the raw image, a JPEG (cv2, quality 90), the CFAR cells as int32
    (range, beam) pairs, the paper's rectangles (int32 corners, 128 bits each; single cells as one int32
    pair; and :func:`rectangle_code`), zlib / lzma / bz2 (:func:`compressed_bits`), and waterline's
    lossless encoding (``encode_contacts``). Also the contact and rectangle counts."""
    img = np.asarray(image)
    img8 = img if img.dtype == np.uint8 else cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    ok, jpeg = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise FrameError("cv2 could not JPEG-encode the image")
    shape = (int(img.shape[0]), int(img.shape[1]))
    rect = rectangles(cells, shape)
    single = int(np.count_nonzero((rect[:, 0] == rect[:, 2]) & (rect[:, 1] == rect[:, 3])))
    n_cells = int(np.sum((rect[:, 2] - rect[:, 0] + 1) * (rect[:, 3] - rect[:, 1] + 1)))  # unique cells
    return {
        "contacts": n_cells,
        "rectangles": len(rect) - single,
        "single_cells": single,
        "raw_image": img.size * img.itemsize * 8,
        "jpeg": len(jpeg) * 8,
        "int32_pairs": n_cells * 64,
        "rectangles_int32": (len(rect) - single) * 128 + single * 64,
        "rectangles_exp_golomb": rectangle_code_bits(rect),
        **compressed_bits(cells, shape),
        "encoded": len(encode_contacts(cells, shape)) * 8,
    }


def size_rows(images: Iterable[tuple[str, NDArray]], cfg: CfarConfig) -> list[dict[str, float | str]]:
    """One row per (name, image): CFAR with ``cfg``, then every representation's size and our codec's speed."""
    rows: list[dict[str, float | str]] = []
    for name, image in images:
        cells = contacts(cfar_detect(image, cfg))
        row: dict[str, float | str] = {"image": name, **size_table(image, cells)}
        t0 = time.perf_counter()
        blob = encode_contacts(cells, image.shape)
        t1 = time.perf_counter()
        decode_contacts(blob)
        row["encode_ms"] = (t1 - t0) * 1e3
        row["decode_ms"] = (time.perf_counter() - t1) * 1e3
        row["bits_per_contact"] = float(row["encoded"]) / max(1, len(cells))
        rows.append(row)
    return rows
