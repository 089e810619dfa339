"""Who is on the team: the AUVs' modem ids."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

from protocol.errors import WaterlineError


def robot_ids(auvs: Sequence[str], configured: Mapping[str, int]) -> dict[str, int]:
    """Modem ids of the AUVs: configured ones, else the number in the name (``auv3`` -> 3), else by order."""
    ids: dict[str, int] = {}
    for name in auvs:
        if name in configured:
            ids[name] = configured[name]
            continue
        m = re.search(r"(\d+)$", name)
        ids[name] = int(m.group(1)) if m and 0 < int(m.group(1)) < 256 else 0
    taken = set(v for v in ids.values() if v)
    free = (i for i in range(1, 256) if i not in taken)
    for name in auvs:
        if ids[name] == 0:
            ids[name] = next(free)
    if len(set(ids.values())) != len(ids):
        raise WaterlineError(f"AUV modem ids collide: {ids}")
    return ids
