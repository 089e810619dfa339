"""A replay's LiDAR front end in a child process, beside the rest of the USV half.

The USV's LiDAR front end (VLP-32C packets and VN-100 attitude -> KISS-ICP -> keyframes with their LiDAR submaps,
onboard_usv.lidar_frontend) depends on the USV's own sensor recordings only. A child process reads those topics
from the same files, runs the front end on them in the order of the reference clock and streams back each
keyframe as a unit of the USV (``/<usv>/lidar/keyframes``, the keyframe pickled: a unit between two processes of
one replay, never recorded), keyed by the packet that completed it, and for a simulated link the USV's ground
truth as it reads it (tools.merge_order). The parent merges those units with the rest
where the packet would have been, and this object, as the USV half's front end, turns them back into keyframes:
the USV half gets the same keyframes at the same points of the run as with the front end inline. At the end the
child hands back the keyframes of the packets still buffered, the scans it assembled, its timings (the parent's
``lidar_odometry`` stage) and the bytes it held.
"""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from drivers.topics import GROUND_TRUTH, IMU_RAW, VELODYNE_PACKETS, robot_topic
from onboard_usv.config import UsvConfig
from onboard_usv.lidar_frontend import LidarFrontEnd, UsvKeyframe, keyframe_bytes
from protocol.errors import WaterlineError
from protocol.timings import Timings
from tools.child_stream import ChildStream, Emit
from tools.clocks import ClockModel
from tools.config import WaterlineConfig
from tools.merge_order import Item, UnitSpan, keyed_with_truth

PROCESS_NAME = "waterline-lidar-front-end"
CHANNELS = (VELODYNE_PACKETS, IMU_RAW)  # what the front end reads
KEYFRAMES = "lidar/keyframes"  # the child's units: one keyframe each


@dataclass(frozen=True, slots=True)
class _End:
    """What the child hands back after its last keyframe unit."""

    keyframes: list[UsvKeyframe]  # of the packets still buffered at the end
    scans: int
    timings_ms: dict[str, list[float]]
    recent_slices_bytes: int
    span: UnitSpan


def _run(emit: Emit, paths: list[Path], usv: str, cfg: WaterlineConfig, stream: int, truth: bool) -> _End:
    """The child's work: the USV's front-end topics through ``LidarFrontEnd``, each keyframe emitted as a keyed unit
    stamped with the log time of the packet that completed it, and (with ``truth``) the USV's ground truth as
    truth items."""
    src = ReplaySource(paths, follow_s=cfg.replay.follow_s)
    clocks = ClockModel.from_files(src.files)
    timings = Timings()
    front_end = LidarFrontEnd(usv, src.info, kiss_on_one_thread(cfg.usv), timings)
    topics = [robot_topic(usv, c) for c in (*CHANNELS, *((GROUND_TRUTH,) if truth else ()))]
    out_topic = robot_topic(usv, KEYFRAMES)
    span = UnitSpan()
    for kind, key, x in keyed_with_truth(src, clocks, {usv: stream}, lambda _robot: topics, truth=truth):
        if kind == "truth":
            emit((kind, key, x))
            continue
        for kf in front_end.feed(x):
            emit(("unit", key, RawMessage(out_topic, pickle.dumps(kf, protocol=pickle.HIGHEST_PROTOCOL), x.log_time)))
        span = span.counted(key)
    last = front_end.finish()
    return _End(last, front_end.scans, timings.ms, front_end.held_bytes()["usv_recent_slices"], span)


def kiss_on_one_thread(cfg: UsvConfig) -> UsvConfig:
    """KISS-ICP on one thread where the config leaves it every core: the replay's other processes (the rest of
    the USV half, the AUV halves) hold the other cores, and threads of its own would only contend with them."""
    if cfg.odometry.max_num_threads != 0:
        return cfg
    return cfg.model_copy(update={"odometry": cfg.odometry.model_copy(update={"max_num_threads": 1})})


class LidarFrontEndProcess:
    """The child of one replay: ``items()`` (keyed keyframe units) for the replay's merge; and, given to the
    ``UsvPipeline`` as its front end, ``feed`` (a keyframe unit -> its keyframe) and ``finish`` (the last keyframes),
    with ``keyframes``, ``scans``, ``timings`` and ``held_bytes()`` as ``LidarFrontEnd`` has them."""

    def __init__(self, paths: list[Path], usv: str, cfg: WaterlineConfig, stream: int, *, truth: bool = False) -> None:
        """``stream``: the USV's stream number in the replay's merge order; ``truth``: also stream the USV's ground
        truth (the simulated channel's ranges), which the rest of the USV half then does not read."""
        self.child = ChildStream(_run, (list(paths), usv, cfg, stream, truth), name=PROCESS_NAME, what="the LiDAR front end")
        self.usv = usv
        self.timings = Timings()
        self.keyframes: list[UsvKeyframe] = []
        self.scans = 0
        self.sent = 0  # keyframe units the child sent (the run loop counts them as units)
        self._recent_slices_bytes = 0
        self.span = UnitSpan()

    def items(self) -> Iterator[Item]:
        """The keyframe units (and truth) in order; raises WaterlineError if the child failed."""
        for item in self.child.items():
            self.sent += item[0] == "unit"
            yield item

    def feed(self, msg: RawMessage) -> list[UsvKeyframe]:
        if msg.channel != KEYFRAMES:
            return []
        kf: UsvKeyframe = pickle.loads(msg.data)
        self.keyframes.append(kf)
        return [kf]

    def finish(self) -> list[UsvKeyframe]:
        """The keyframes of the packets the child had buffered at the end (after every keyframe unit)."""
        if not self.child.done:
            raise WaterlineError("the LiDAR front end's process has not sent its last keyframe unit yet")
        end: _End = self.child.result
        self.scans, self._recent_slices_bytes, self.span = end.scans, end.recent_slices_bytes, end.span
        for stage, ms in end.timings_ms.items():
            self.timings.ms.setdefault(stage, []).extend(ms)
        self.keyframes.extend(end.keyframes)
        return list(end.keyframes)

    def held_bytes(self) -> dict[str, int]:
        """Bytes of point data held, by store: the keyframes here, the recent slices in the child (0 until its end)."""
        return {**keyframe_bytes(self.keyframes), "usv_recent_slices": self._recent_slices_bytes}

    def close(self) -> None:
        """Stop the child (at once if the run ended early) and reap it."""
        self.child.close()
