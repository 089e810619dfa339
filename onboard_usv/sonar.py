"""AUV keyframe messages to sonar points: polar cells -> Cartesian 2-D points in the AUV's body frame.

An imaging sonar loses each echo's elevation. A vertical surface (a piling, a pylon, a wall) is met first by the ray
of the vertical fan nearest the horizontal, at its horizontal distance; the fan's lower rays meet the same surface
deeper down, farther along the beam, so that one surface gives a run of contacts along the beam, from its distance
out by up to 1 / cos(fan) - 1 of it. Placing every contact on the fan's axis (`centre`) puts a wall seen by a fan
tilted 10 deg down 1-1.5 % of its range too close; `leading_edge` places every contact of a run at the run's
first range on the ray nearest the horizontal, where the surface stands.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from onboard_usv.registration_config import SubmapConfig
from protocol.contacts import decode_contacts
from protocol.geometry import FloatArray, rotation_rpy
from protocol.message import KeyframeMessage, SonarGeometry


def echo_starts(cells: NDArray[np.int64], gap_cells: int) -> NDArray[np.int64]:
    """Per contact cell (range index, beam index), the range index where its run begins: the contacts of one beam
    whose ranges follow each other with at most `gap_cells` empty cells between them form one run."""
    order = np.lexsort((cells[:, 0], cells[:, 1]))
    r, b = cells[order, 0], cells[order, 1]
    new = np.ones(len(r), dtype=bool)
    new[1:] = (b[1:] != b[:-1]) | (r[1:] - r[:-1] > gap_cells + 1)
    first = np.maximum.accumulate(np.where(new, np.arange(len(r)), 0))
    out = np.empty(len(r), dtype=np.int64)
    out[order] = r[first]
    return out


def level_points(
    cells: NDArray[np.int64], sonar: SonarGeometry, roll_rad: float, pitch_rad: float, cfg: SubmapConfig
) -> FloatArray:
    """Contact cells (range index, beam index) of a sonar mounted as `sonar.extrinsic` on a body at `roll_rad`,
    `pitch_rad` as 2-D points (x forward, y left), placed as `cfg.sonar_elevation` says: `leading_edge` in the level
    body frame (the body's roll and pitch undone), `centre` in the body frame itself, flattened."""
    if len(cells) == 0:
        return np.zeros((0, 2))
    if cfg.sonar_elevation == "centre":
        flat: FloatArray = sonar.body_points(cells)[:, :2]
        return flat
    level = rotation_rpy(roll_rad, pitch_rad, 0.0)
    gap = int(cfg.sonar_echo_gap_m / sonar.range_resolution)
    cells = np.column_stack((echo_starts(cells, gap), cells[:, 1]))
    elevation = sonar.horizontal_elevations(cells, level, math.radians(cfg.sonar_vertical_aperture_deg) / 2.0)
    out: FloatArray = (sonar.body_points(cells, elevation) @ level.T)[:, :2]
    return out


def sonar_points(msg: KeyframeMessage, cfg: SubmapConfig) -> FloatArray:
    """The message's contacts as 2-D points in the AUV's body frame (`level_points` at the keyframe's roll and
    pitch)."""
    cells, _ = decode_contacts(msg.contacts)
    _, _, _, roll, pitch, _ = msg.pose
    return level_points(cells, msg.sonar, roll, pitch, cfg)
