"""A VLP-32C beam model from the factory table (docs/WIRE_FORMATS.md §1), for the simulator's physics tests only."""

from __future__ import annotations

import numpy as np

from tools.sim.lidar import BeamModel

ELEV_DEG = np.array(
    [
        -25.0,
        -1.0,
        -1.667,
        -15.639,
        -11.31,
        0.0,
        -0.667,
        -8.843,
        -7.254,
        0.333,
        -0.333,
        -6.148,
        -5.333,
        1.333,
        0.667,
        -4.0,
        -4.667,
        1.667,
        1.0,
        -3.667,
        -3.333,
        3.333,
        2.333,
        -2.667,
        -3.0,
        7.0,
        4.667,
        -2.333,
        -2.0,
        15.0,
        10.333,
        -1.333,
    ]
)
AZ_OFF_DEG = np.array(
    [
        1.4,
        -4.2,
        1.4,
        -1.4,
        1.4,
        -1.4,
        4.2,
        -1.4,
        1.4,
        -4.2,
        1.4,
        -1.4,
        4.2,
        -1.4,
        4.2,
        -1.4,
        1.4,
        -4.2,
        1.4,
        -4.2,
        4.2,
        -1.4,
        1.4,
        -1.4,
        1.4,
        -1.4,
        1.4,
        -4.2,
        4.2,
        -1.4,
        1.4,
        -1.4,
    ]
)
FIRING_OFFSETS_S = (55.296 * np.arange(12)[:, None] + 2.304 * (np.arange(32)[None] // 2)) * 1e-6


def directions(azimuth_deg: np.ndarray, rate_deg_s: float) -> np.ndarray:
    """(B, 32, 3) unit rays, x forward, y left, z up; Velodyne azimuth is clockwise from x."""
    alpha = np.radians(
        azimuth_deg[:, None] + rate_deg_s * (FIRING_OFFSETS_S[0] - FIRING_OFFSETS_S[0, 0])[None] + AZ_OFF_DEG[None]
    )
    om = np.radians(ELEV_DEG)[None]
    return np.stack([np.cos(om) * np.cos(alpha), -np.cos(om) * np.sin(alpha), np.sin(om) * np.ones_like(alpha)], axis=-1)


VLP32C_TABLE_MODEL = BeamModel(directions, FIRING_OFFSETS_S)
