"""The AUVs as the USV hears them: modem frames -> keyframe messages -> per-segment chains of sonar keyframes.

Frames are reassembled into messages (protocol.frames), decoded, and their contacts turned into sonar points in
the keyframe's frame. Each AUV's keyframes form a chain that only grows in time: a late (reordered or re-sent)
keyframe is dropped; a newer keyframe counted from the start again means the AUV restarted with a new own frame,
and its keyframes form a new segment ``<robot>.boot<k>`` (onboard_usv.segments). A keyframe's sonar submap
stacks the ``submaps.sonar_window`` keyframes before it in its own frame; the chain only grows, so a submap that
fell out of the bounded cache is rebuilt identically.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field

from onboard_usv.config import UsvConfig
from onboard_usv.segments import base_robot, segment_name
from onboard_usv.sonar import sonar_points
from onboard_usv.submaps import Submap, build_submap
from protocol.config import FrameConfig
from protocol.contacts import warm_up
from protocol.errors import WaterlineError
from protocol.frames import Reassembler
from protocol.geometry import FloatArray, Pose2
from protocol.message import decode_message

log = logging.getLogger(__name__)


@dataclass(slots=True)
class AuvKeyframe:
    """One received AUV keyframe: its pose in the AUV's own (north-aligned) frame, its height ``z`` (m, up: minus
    the depth), covariance, sonar points."""

    index: int
    stamp: float
    own: Pose2
    z: float
    covariance: FloatArray
    points: FloatArray


@dataclass(frozen=True, slots=True)
class ChainUpdate:
    """A keyframe appended to segment ``segment`` at chain position ``pos``."""

    segment: str
    pos: int
    keyframe: AuvKeyframe


@dataclass(slots=True)
class ChainStats:
    messages: dict[str, int] = field(default_factory=dict)
    messages_rejected: int = 0
    keyframes_dropped: dict[str, int] = field(default_factory=dict)
    auv_restarts: dict[str, int] = field(default_factory=dict)


def _count(d: dict[str, int], key: str) -> None:
    d[key] = d.get(key, 0) + 1


class AuvChains:
    """``feed(frame, t_s)`` with each ``modem/rx`` frame; it returns the keyframes the frame completed."""

    def __init__(self, usv: str, cfg: UsvConfig, frame_cfg: FrameConfig, auv_ids: Mapping[int, str]) -> None:
        self.usv = usv
        self.cfg = cfg
        self.auv_ids = dict(auv_ids)
        self.reassembler = Reassembler(frame_cfg)
        self.chains: dict[str, list[AuvKeyframe]] = {}
        self.stats = ChainStats()
        self._segment: dict[str, str] = {}  # AUV -> its current segment
        self._submaps: OrderedDict[tuple[str, int], Submap] = OrderedDict()
        for r in self.auv_ids.values():
            self._start_segment(r)
        warm_up()  # the contact decoder compiled before the first message

    def feed(self, frame: bytes, t_s: float) -> list[ChainUpdate]:
        return [u for robot_id, _seq, payload in self.reassembler.feed(frame, t_s) if (u := self._message(robot_id, payload))]

    def finish(self) -> None:
        """End of input: count messages still missing fragments."""
        self.reassembler.finish()

    def _message(self, robot_id: int, payload: bytes) -> ChainUpdate | None:
        robot = self.auv_ids.get(robot_id)
        try:
            msg = decode_message(payload)
            pts = sonar_points(msg, self.cfg.submaps)
        except WaterlineError as e:
            self.stats.messages_rejected += 1
            log.warning("%s: rejected a keyframe message from robot id %d: %s", self.usv, robot_id, e)
            return None
        if robot is None or msg.robot_id != robot_id:
            self.stats.messages_rejected += 1
            log.warning("%s: keyframe message from unknown robot id %d", self.usv, robot_id)
            return None
        _count(self.stats.messages, robot)
        x, y, z, _, _, yaw = msg.pose
        kf = AuvKeyframe(msg.keyframe_index, msg.stamp, (x, y, yaw), z, msg.covariance_matrix(), pts)
        seg = self._segment[robot]
        chain = self.chains[seg]
        if chain and kf.stamp <= chain[-1].stamp:
            _count(self.stats.keyframes_dropped, robot)
            log.warning("%s: dropped late keyframe %d of %s (the chain is at %d)", self.usv, kf.index, seg, chain[-1].index)
            return None
        if chain and kf.index <= chain[-1].index:
            seg = self._start_segment(robot)
            _count(self.stats.auv_restarts, robot)
            log.warning(
                "%s: %s restarted (keyframe %d after %d): its keyframes now form segment %s, in its own frame until it merges",
                self.usv,
                robot,
                kf.index,
                chain[-1].index,
                seg,
            )
            chain = self.chains[seg]
        chain.append(kf)
        return ChainUpdate(seg, len(chain) - 1, kf)

    def _start_segment(self, robot: str) -> str:
        seg = segment_name(robot, sum(1 for s in self.chains if base_robot(s) == robot))
        self.chains[seg] = []
        self._segment[robot] = seg
        return seg

    def window(self, segment: str, pos: int) -> list[AuvKeyframe]:
        """The keyframes pos-w_s..pos of the segment (``submaps.sonar_window``), oldest first: keyframe pos's submap."""
        return self.chains[segment][max(0, pos - self.cfg.submaps.sonar_window) : pos + 1]

    def submap(self, segment: str, pos: int) -> Submap:
        """Keyframes pos-w_s..pos of the segment in keyframe pos's own frame; the ``submaps.sonar_cache`` most
        recently used are kept."""
        key = (segment, pos)
        sub = self._submaps.get(key)
        if sub is not None:
            self._submaps.move_to_end(key)
            return sub
        kfs = self.window(segment, pos)
        sub = self._submaps[key] = build_submap(
            [k.own for k in kfs], [k.points for k in kfs], len(kfs) - 1, self.cfg.submaps.sonar_window, self.cfg.submaps.cell_m
        )
        if len(self._submaps) > self.cfg.submaps.sonar_cache:
            self._submaps.popitem(last=False)
        return sub

    def held_bytes(self) -> dict[str, int]:
        return {
            "auv_points": int(sum(k.points.nbytes for chain in self.chains.values() for k in chain)),
            "auv_submap_cache": int(sum(a.nbytes for a in self._submaps.values())),
        }
