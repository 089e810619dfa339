"""AUV keyframe messages to sonar points: polar cells -> Cartesian 2-D points (elevation 0) in the body frame."""

from __future__ import annotations

import numpy as np

from protocol.contacts import decode_contacts
from protocol.geometry import FloatArray
from protocol.message import KeyframeMessage


def sonar_points(msg: KeyframeMessage) -> FloatArray:
    """The message's contacts as 2-D points (elevation 0) in the AUV body frame, through the sonar extrinsic."""
    cells, _ = decode_contacts(msg.contacts)
    if len(cells) == 0:
        return np.zeros((0, 2))
    return msg.sonar.body_points(cells)[:, :2]
