"""Message sizes of one sonar keyframe under each representation, for the side-by-side size table."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.contacts import encode_contacts, rectangles

JPEG_QUALITY = 90


def size_table(image: NDArray, cells: NDArray) -> dict[str, int]:
    """Bits needed to send one ping as: the raw image, a JPEG (cv2, quality 90), the CFAR cells as int32
    (range, beam) pairs, the paper's rectangles (int32 corners, 128 bits each; single cells as one int32
    pair), and our lossless encoding (``encode_contacts``). Also the contact and rectangle counts."""
    img = np.asarray(image)
    img8 = img if img.dtype == np.uint8 else cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    ok, jpeg = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("cv2 could not JPEG-encode the image")
    rect = rectangles(cells, img.shape)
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
        "encoded": len(encode_contacts(cells, img.shape)) * 8,
    }
