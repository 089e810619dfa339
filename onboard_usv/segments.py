"""Names of an AUV's trajectory segments: a rebooted AUV restarts its keyframe counter and its own frame.

Segment 0 is the AUV's own name; segment k > 0 is ``<robot>.boot<k>``. Each segment is a robot of its own in the
merged graph (its own frame, merged by its own inter-robot closures) and in the outputs
(``trajectories/<robot>.boot<k>.tum``); evaluation scores it against its AUV's ground truth.
"""

from __future__ import annotations

import re

_SEGMENT = re.compile(r"^(?P<robot>.+)\.boot(?P<k>[1-9][0-9]*)$")


def segment_name(robot: str, k: int) -> str:
    """The name of segment ``k`` (0 = before any restart) of ``robot``."""
    return robot if k == 0 else f"{robot}.boot{k}"


def base_robot(name: str) -> str:
    """The AUV a segment name belongs to (a plain robot name is its own)."""
    m = _SEGMENT.match(name)
    return m["robot"] if m else name
