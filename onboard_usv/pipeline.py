"""The USV half wired together: VLP-32C packets and modem frames in, one merged estimate out.

LiDAR: packets -> revolutions -> height/roll/pitch correction and waterline crop -> KISS-ICP -> keyframes with
a 2-D slice near the waterline. AUVs: frames -> messages -> sonar points in each AUV keyframe's frame.
Loop closure: submap descriptors propose (AUV keyframe, USV keyframe) pairs, registration without an initial
guess (or around the merged estimate once an AUV is merged), the overlap gate, PCM per AUV, and the merged
GTSAM graph. The same object runs live and in replay.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import OrderedDict, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np
from numpy.typing import NDArray

from drivers import vectornav
from drivers.source import RawMessage, RobotInfo
from drivers.velodyne import RevolutionAssembler, Scan
from onboard_auv.keyframes import KeyframeSelector
from onboard_usv.config import UsvConfig
from onboard_usv.descriptors import CandidateIndex, range_histogram
from onboard_usv.graph import MergedGraph
from onboard_usv.lidar_odometry import LidarOdometry
from onboard_usv.lidar_preprocess import preprocess_scan, waterline_slice
from onboard_usv.pcm import Closure as PcmClosure
from onboard_usv.pcm import pcm_select
from onboard_usv.registration import RegistrationResult, register
from onboard_usv.segments import base_robot, segment_name
from onboard_usv.sonar import sonar_points
from onboard_usv.submaps import build_submap, voxel_downsample_2d
from protocol.config import FrameConfig
from protocol.errors import WaterlineError
from protocol.frames import Reassembler
from protocol.geometry import se2_between, wrap_angle
from protocol.message import decode_message

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
Pose2 = tuple[float, float, float]


@dataclass(slots=True)
class UsvKeyframe:
    index: int
    stamp: float
    odom: Pose2
    map_points: FloatArray  # the waterline slice voxel-downsampled to the submap cell, kept for the map
    heading: float | None  # compass yaw (ENU) of the body at the keyframe, when the USV has an IMU


@dataclass(slots=True)
class AuvKeyframe:
    index: int
    stamp: float
    own: Pose2
    depth: float
    covariance: FloatArray
    points: FloatArray


@dataclass(frozen=True, slots=True)
class ClosureRecord:
    """One registration tried: what it found and what happened to it."""

    robot: str
    auv_index: int
    usv_index: int
    auv_stamp: float
    usv_stamp: float
    pose: Pose2
    overlap: float
    rmse: float
    score: float
    gate: bool
    guided: bool


@dataclass(slots=True)
class UsvStats:
    scans: int = 0
    usv_keyframes: int = 0
    messages: dict[str, int] = field(default_factory=dict)
    messages_rejected: int = 0
    keyframes_dropped: dict[str, int] = field(default_factory=dict)
    auv_restarts: dict[str, int] = field(default_factory=dict)
    candidates: int = 0
    registrations: int = 0
    gate_passed: int = 0
    pcm_kept: dict[str, int] = field(default_factory=dict)
    timings_ms: dict[str, list[float]] = field(default_factory=dict)

    def timed(self, key: str, ms: float) -> None:
        self.timings_ms.setdefault(key, []).append(ms)


class UsvPipeline:
    """The USV: ``process(RawMessage)`` for its own sensors and ``/<usv>/modem/rx`` frames; ``estimate()``."""

    def __init__(self, robot: str, info: RobotInfo, cfg: UsvConfig, frame_cfg: FrameConfig, auv_ids: Mapping[int, str]) -> None:
        self.robot = robot
        self.cfg = cfg
        self.auv_ids = dict(auv_ids)
        self.assembler = RevolutionAssembler(cfg.velodyne)
        self.lidar_extrinsic = info.extrinsic(robot, "velodyne")
        # the LiDAR's height above water is the extrinsic's z when the recording gives one
        pre = cfg.lidar_preprocess
        if f"{robot}.velodyne" in info.extrinsics:
            pre = pre.model_copy(update={"lidar_height_m": self.lidar_extrinsic.z})
        self.preprocess_cfg = pre
        self.imu_extrinsic = info.extrinsic(robot, "imu")
        self.odometry = LidarOdometry(cfg.odometry)
        self.selector = KeyframeSelector(cfg.keyframes)
        self.reassembler = Reassembler(frame_cfg)
        self.graph = MergedGraph(cfg.graph, anchor=robot)
        self._estimate: dict[str, dict[int, Pose2]] | None = None
        self.usv: list[UsvKeyframe] = []
        self.usv_index = CandidateIndex(cfg.candidates.n_bins)
        self._usv_submaps: dict[int, FloatArray] = {}
        # full-resolution slices of the newest keyframes only: what the next LiDAR submap needs
        self._recent_slices: deque[FloatArray] = deque(maxlen=cfg.submaps.lidar_window + 1)
        # AUV submaps are rebuilt exactly from the chain when needed again: only the recently used ones are kept
        self._auv_submaps: OrderedDict[tuple[str, int], FloatArray] = OrderedDict()
        # per AUV trajectory segment (onboard_usv.segments): the AUV's name until it restarts, then <robot>.boot<k>
        self.auv: dict[str, list[AuvKeyframe]] = {}
        self.auv_index: dict[str, CandidateIndex] = {}
        self.closures: dict[str, list[tuple[ClosureRecord, RegistrationResult]]] = {}
        self.kept: dict[str, list[int]] = {}
        self._segment: dict[str, str] = {}  # AUV -> its current segment
        for r in self.auv_ids.values():
            self._start_segment(r)
        self.records: list[ClosureRecord] = []
        self._tried: set[tuple[str, int, int]] = set()
        self._roll_pitch = (0.0, 0.0)
        self._heading: float | None = None
        self._packets: list[bytes] = []
        self._packet_times: list[int] = []
        self.stats = UsvStats()

    # ------------------------------------------------------------------------------------------- input
    def process(self, msg: RawMessage) -> None:
        channel = msg.channel
        if channel == "velodyne/packets":
            # packets are decoded in small batches (vectorised); a batch spans ~20 ms of a 100 ms revolution
            self._packets.append(msg.data)
            self._packet_times.append(msg.log_time)
            if len(self._packets) >= self.cfg.velodyne_batch:
                self._decode_packets()
        elif channel == "imu/raw":
            rec = vectornav.decode_unit(msg.data)
            att = vectornav.attitude_from(rec) if rec is not None else None
            if att is not None:
                body = vectornav.body_attitude(att, self.imu_extrinsic)
                self._roll_pitch = (body.roll, body.pitch)
                self._heading = body.yaw
        elif channel == "modem/rx":
            for robot_id, _seq, payload in self.reassembler.feed(msg.data, msg.log_time * 1e-9):
                self._message(robot_id, payload)

    def _decode_packets(self) -> None:
        packets, times = self._packets, self._packet_times
        self._packets, self._packet_times = [], []
        for scan in self.assembler.feed_many(packets, times):
            self._scan(scan)

    def finish(self) -> None:
        """End of input: decode buffered packets, count messages still missing fragments, solve once more."""
        if self._packets:
            self._decode_packets()
        self.reassembler.finish()
        self._update()

    def _scan(self, scan: Scan) -> None:
        t0 = time.perf_counter()
        scan = self._to_body(scan)
        scan = preprocess_scan(scan, *self._roll_pitch, self.preprocess_cfg)
        pose4 = self.odometry.register(scan)
        t1 = time.perf_counter()
        self.stats.timed("lidar_odometry", (t1 - t0) * 1e3)
        self.stats.scans += 1
        odom = (float(pose4[0, 3]), float(pose4[1, 3]), math.atan2(pose4[1, 0], pose4[0, 0]))
        stamp = scan.stamp_ns * 1e-9
        if not self.selector.offer(stamp, odom):
            return
        cut = waterline_slice(scan.points, self.preprocess_cfg.h_max_m).astype(np.float64)
        kf = UsvKeyframe(len(self.usv), stamp, odom, voxel_downsample_2d(cut, self.cfg.submaps.cell), self._heading)
        self.usv.append(kf)
        self._recent_slices.append(cut)
        self.stats.usv_keyframes += 1
        self.graph.add_usv_keyframe(kf.index, kf.stamp, kf.odom)
        desc = self._descriptor(self._new_usv_submap())
        self.usv_index.add(kf.index, desc)
        for robot, index in self.auv_index.items():
            if len(index):
                self._match_candidates(robot, [(pos, kf.index) for pos, _ in index.query(desc, self.cfg.candidates.k)])
        self._update()

    def _to_body(self, scan: Scan) -> Scan:
        """Sensor-frame points into the body frame (mounting rotation and horizontal offset; height later)."""
        e = self.lidar_extrinsic
        if (e.x, e.y, e.roll, e.pitch, e.yaw) == (0.0, 0.0, 0.0, 0.0, 0.0):
            return scan
        pts = scan.points.copy()
        pts[:, :3] = (pts[:, :3].astype(np.float64) @ e.rotation().T + np.array([e.x, e.y, 0.0])).astype(pts.dtype)
        return dataclasses.replace(scan, points=pts)

    def _update(self) -> None:
        t0 = time.perf_counter()
        self.graph.update()
        self._estimate = None
        self.stats.timed("graph_update", (time.perf_counter() - t0) * 1e3)

    def estimate(self) -> dict[str, dict[int, Pose2]]:
        """Current estimate: robot -> keyframe index -> (x, y, theta); own frame for robots not merged."""
        if self._estimate is None:
            self._estimate = {
                r: {int(i): (float(p[0]), float(p[1]), float(p[2])) for i, p in zip(tr.index, tr.pose, strict=True)}
                for r, tr in self.graph.estimate().items()
            }
        return self._estimate

    def _message(self, robot_id: int, payload: bytes) -> None:
        robot = self.auv_ids.get(robot_id)
        try:
            msg = decode_message(payload)
            pts = sonar_points(msg)
        except WaterlineError as e:
            self.stats.messages_rejected += 1
            log.warning("%s: rejected a keyframe message from robot id %d: %s", self.robot, robot_id, e)
            return
        if robot is None or msg.robot_id != robot_id:
            self.stats.messages_rejected += 1
            log.warning("%s: keyframe message from unknown robot id %d", self.robot, robot_id)
            return
        self.stats.messages[robot] = self.stats.messages.get(robot, 0) + 1
        x, y, z, _, _, yaw = msg.pose
        kf = AuvKeyframe(msg.keyframe_index, msg.stamp, (x, y, yaw), z, msg.covariance_matrix(), pts)
        seg = self._segment[robot]
        chain = self.auv[seg]
        if chain and kf.stamp <= chain[-1].stamp:
            # the chain only grows in time: a late (reordered or re-sent) keyframe
            self.stats.keyframes_dropped[robot] = self.stats.keyframes_dropped.get(robot, 0) + 1
            log.warning("%s: dropped late keyframe %d of %s (the chain is at %d)", self.robot, kf.index, seg, chain[-1].index)
            return
        if chain and kf.index <= chain[-1].index:
            # newer but counted from the start again: the AUV restarted, with a new own frame
            seg = self._start_segment(robot)
            self.stats.auv_restarts[robot] = self.stats.auv_restarts.get(robot, 0) + 1
            log.warning("%s: %s restarted (keyframe %d after %d): its keyframes now form segment %s, in its own frame until "
                        "it merges", self.robot, robot, kf.index, chain[-1].index, seg)
            chain = self.auv[seg]
        chain.append(kf)
        self.graph.add_auv_keyframe(seg, kf.index, kf.stamp, kf.own, kf.covariance)
        pos = len(chain) - 1
        submap = self._auv_submap(seg, pos)
        if len(submap) < self.cfg.candidates.min_sonar_points or not len(self.usv_index):
            return  # too little sonar structure to tell one place from another
        desc = self._descriptor(submap)
        self.auv_index[seg].add(pos, desc)
        t0 = time.perf_counter()
        hits = [j for j, _ in self.usv_index.query(desc, self.cfg.candidates.k)] + self._nearby_usv(seg, kf.index)
        self.stats.timed("candidates", (time.perf_counter() - t0) * 1e3)
        self._match_candidates(seg, [(pos, j) for j in dict.fromkeys(hits)])
        self._update()

    def _start_segment(self, robot: str) -> str:
        """A new trajectory segment of AUV ``robot``: a chain, candidate index and closures of its own."""
        seg = segment_name(robot, sum(1 for s in self.auv if base_robot(s) == robot))
        self.auv[seg] = []
        self.auv_index[seg] = CandidateIndex(self.cfg.candidates.n_bins)
        self.closures[seg] = []
        self.kept[seg] = []
        self._segment[robot] = seg
        return seg

    # ------------------------------------------------------------------------------------------- submaps
    def _descriptor(self, submap: FloatArray) -> FloatArray:
        return range_histogram(submap, self.cfg.candidates.n_bins, self.cfg.candidates.r_max)

    def _new_usv_submap(self) -> FloatArray:
        """The newest USV keyframe j's submap: keyframes j-w_L..j in its frame. Fixed once j exists, so it is
        built once, from the full-resolution slices of the window (older slices are not kept)."""
        j = len(self.usv) - 1
        slices = list(self._recent_slices)
        poses = [k.odom for k in self.usv[j + 1 - len(slices) :]]
        sub = self._usv_submaps[j] = build_submap(poses, slices, len(slices) - 1, self.cfg.submaps.lidar_window, self.cfg.submaps.cell)
        return sub

    def _auv_submap(self, robot: str, pos: int) -> FloatArray:
        """AUV keyframes i-w_s..i (by arrival) in keyframe i's own frame (the chain only grows, so a rebuilt
        submap is the same); the ``submaps.sonar_cache`` most recently used are kept."""
        key = (robot, pos)
        sub = self._auv_submaps.get(key)
        if sub is None:
            chain = self.auv[robot]
            lo = max(0, pos - self.cfg.submaps.sonar_window)
            kfs = chain[lo : pos + 1]
            sub = self._auv_submaps[key] = build_submap([k.own for k in kfs], [k.points for k in kfs], pos - lo, self.cfg.submaps.sonar_window, self.cfg.submaps.cell)
            if len(self._auv_submaps) > self.cfg.submaps.sonar_cache:
                self._auv_submaps.popitem(last=False)
        else:
            self._auv_submaps.move_to_end(key)
        return sub

    def held_bytes(self) -> dict[str, int]:
        """Bytes of point data the USV holds, by store: what grows with the keyframes besides the graph."""
        def nbytes(arrays: Iterable[FloatArray]) -> int:
            return int(sum(a.nbytes for a in arrays))

        return {
            "usv_submaps": nbytes(self._usv_submaps.values()),
            "usv_map_points": nbytes(k.map_points for k in self.usv),
            "usv_recent_slices": nbytes(self._recent_slices),
            "auv_points": nbytes(k.points for chain in self.auv.values() for k in chain),
            "auv_submap_cache": nbytes(self._auv_submaps.values()),
        }

    def _nearby_usv(self, robot: str, auv_index: int) -> list[int]:
        """Once merged: USV keyframes whose estimate lies within ``merged_radius`` of the AUV keyframe's, nearest first."""
        if not self.graph.is_merged(robot):
            return []
        est = self.estimate()
        a = est.get(robot, {}).get(auv_index)
        usv = est.get(self.robot, {})
        if a is None or not usv:
            return []
        idx = np.fromiter(usv.keys(), dtype=np.int64)
        xy = np.array([usv[i][:2] for i in idx])
        d = np.hypot(xy[:, 0] - a[0], xy[:, 1] - a[1])
        order = np.argsort(d)[: self.cfg.candidates.k]
        return [int(idx[o]) for o in order if d[o] <= self.cfg.candidates.merged_radius]

    # ------------------------------------------------------------------------------------------- closures
    def _match_candidates(self, robot: str, pairs: list[tuple[int, int]]) -> None:
        chain = self.auv[robot]
        new = False
        for pos, j in pairs:
            key = (robot, chain[pos].index, j)
            if key in self._tried:
                continue
            self._tried.add(key)
            self.stats.candidates += 1
            guess = self._guess(robot, chain[pos], j)
            source = self._auv_submap(robot, pos)
            target = self._usv_submaps[j]
            res = register(source, target, self.cfg.registration, initial_guess=guess)
            self.stats.registrations += 1
            self.stats.timed("registration_global", res.timings.get("global_ms", 0.0))
            self.stats.timed("registration_refine", res.timings.get("refine_ms", 0.0))
            gate = res.success and self._heading_agrees(chain[pos], self.usv[j], res.pose[2])
            rec = ClosureRecord(robot, chain[pos].index, j, chain[pos].stamp, self.usv[j].stamp, res.pose, res.overlap, res.rmse, res.score, gate, guess is not None)
            self.records.append(rec)
            if gate:
                self.stats.gate_passed += 1
                self.closures[robot].append((rec, res))
                new = True
        if new:
            self._select(robot)

    def _heading_agrees(self, auv: AuvKeyframe, usv: UsvKeyframe, theta: float) -> bool:
        """Whether a closure's rotation matches the two compasses: the AUV's own frame is north-aligned (its
        EKF yaw is the VN-100's), so the AUV's heading relative to the USV's is known to a few degrees."""
        gate = self.cfg.heading_gate_deg
        if gate is None or usv.heading is None:
            return True
        return abs(float(wrap_angle(theta - (auv.own[2] - usv.heading)))) <= math.radians(gate)

    def _guess(self, robot: str, kf: AuvKeyframe, j: int) -> Pose2 | None:
        """The merged estimate of AUV keyframe ``kf`` in USV keyframe ``j``'s frame, once the AUV is merged."""
        if not self.graph.is_merged(robot):
            return None
        est = self.estimate()
        a, u = est.get(robot, {}).get(kf.index), est.get(self.robot, {}).get(j)
        if a is None or u is None:
            return None
        return se2_between(u, a)

    def _select(self, robot: str) -> None:
        """PCM over this AUV's gated closures; the kept clique replaces its inter-robot factors."""
        t0 = time.perf_counter()
        cands = self.closures[robot]
        pcm_closures = [
            PcmClosure(self.robot, rec.usv_index, robot, rec.auv_index, gtsam.Pose2(*rec.pose), np.linalg.inv(res.information + 1e-9 * np.eye(3)))
            for rec, res in cands
        ]
        chains = {self.robot: self.graph.odometry_chain(self.robot), robot: self.graph.odometry_chain(robot)}
        kept = list(pcm_select(pcm_closures, chains, self.cfg.pcm).kept_indices)
        self.stats.timed("pcm", (time.perf_counter() - t0) * 1e3)
        self.kept[robot] = kept
        self.stats.pcm_kept[robot] = len(kept)
        self.graph.set_inter_robot(robot, [(cands[k][0].auv_index, cands[k][0].usv_index, cands[k][0].pose, cands[k][1].information) for k in kept])
