"""The NMEA 0183 sentence checksum, shared by the Nortek $PNOR sentences, VectorNav $VN sentences and the
GPS sentence a Velodyne position packet carries."""

from __future__ import annotations

import numpy as np


def nmea_checksum(body: bytes | bytearray) -> int:
    """XOR of the bytes between ``$`` and ``*`` (0 for an empty body)."""
    return int(np.bitwise_xor.reduce(np.frombuffer(bytes(body), np.uint8))) if body else 0
