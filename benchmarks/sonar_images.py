"""Synthetic sonar-like polar images for benchmarks and size tests: speckle plus a few structures."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from onboard_auv.config import CfarConfig

# The contact sets the encoders are timed and compared on: CFAR along each beam alone. The background rule
# (the default) leaves the real ping, mostly seabed, a handful of contacts, too few to compare encodings on.
ALONG_BEAMS = CfarConfig(background_factor=None)


def synthetic_ping(rng: np.random.Generator, n_ranges: int = 1000, n_beams: int = 512) -> NDArray[np.uint8]:
    """An 8-bit polar image (nRanges x nBeams): exponential speckle over a range-dependent background,
    2-4 bright structure arcs (walls seen at a slant, a few cells thick) and 3-8 compact blobs (pilings,
    rocks), each with acoustic shadow behind it and speckle fading on the returns themselves."""
    r = np.arange(n_ranges, dtype=np.float64)[:, None]
    b = np.arange(n_beams, dtype=np.float64)[None, :]
    background = 4.0 + 12.0 * np.exp(-(((r - 0.35 * n_ranges) / (0.25 * n_ranges)) ** 2))
    echo = np.zeros((n_ranges, n_beams))
    shadow = np.ones((n_ranges, n_beams))
    for _ in range(rng.integers(2, 5)):
        r0 = rng.uniform(0.15, 0.85) * n_ranges
        slope = rng.uniform(-0.8, 0.8)
        curve = rng.uniform(-1.5, 1.5) * n_ranges / n_beams**2
        b_lo, b_hi = np.sort(rng.uniform(0, n_beams, 2))
        centre = r0 + slope * (b - n_beams / 2) + curve * (b - n_beams / 2) ** 2
        thick = rng.uniform(1.5, 4.0)
        on = (b >= b_lo) & (b <= b_hi)
        echo += on * rng.uniform(120, 220) * np.exp(-0.5 * ((r - centre) / thick) ** 2)
        shadow *= np.where(on & (r > centre + 2 * thick), rng.uniform(0.2, 0.5), 1.0)
    for _ in range(rng.integers(3, 9)):
        rc, bc = rng.uniform(0.1, 0.95) * n_ranges, rng.uniform(0, n_beams)
        sr, sb = rng.uniform(1.5, 5.0), rng.uniform(1.5, 6.0)
        echo += rng.uniform(120, 230) * np.exp(-0.5 * (((r - rc) / sr) ** 2 + ((b - bc) / sb) ** 2))
        shadow *= np.where((np.abs(b - bc) < 2 * sb) & (r > rc + 2 * sr), 0.3, 1.0)
    fading = rng.exponential(1.0, (n_ranges, n_beams))
    intensity = (background * shadow + echo) * fading
    return np.clip(intensity, 0, 255).astype(np.uint8)


def real_ping_image(path: str | Path) -> NDArray[np.uint8]:
    """The 8-bit image of one Oculus v1 SimplePingResult message (16-byte header + payload), parsed with
    struct from the offsets in docs/WIRE_FORMATS.md §2 (no gain rows), independently of the Oculus driver."""
    data = Path(path).read_bytes()
    oculus_id, _src, _dst, msg_id, version, payload = struct.unpack_from("<5HI", data, 0)
    if (oculus_id, msg_id, len(data)) != (0x4F53, 0x23, 16 + payload) or version not in (0, 1):
        raise ValueError(f"{path}: not one complete v1 SimplePingResult message")
    flags, data_size = data[20], data[97]
    n_ranges, n_beams, image_offset, image_size = struct.unpack_from("<HHII", data, 106)
    if data_size != 0 or flags & 0x04 or image_size != n_ranges * n_beams or image_offset + image_size > len(data):
        raise ValueError(f"{path}: expected an 8-bit image without gain rows")
    return np.frombuffer(data, np.uint8, count=image_size, offset=image_offset).reshape(n_ranges, n_beams)
