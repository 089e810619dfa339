"""The AUV half wired together: raw units in, modem frames out.

DVL, IMU and depth units drive the EKF (the IMU's heading through the gyro-compass filter of
``protocol.heading``); every state update offers the pose to the keyframe rule; a keyframe
takes the sonar ping nearest in time, runs CFAR, compresses the contacts and sends one keyframe message as
fixed-size frames. The same object runs on the vehicle (live source) and in replay.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers import mavlink_depth, oculus
from drivers.source import RawMessage, RobotInfo
from drivers.topics import DVL_RAW, IMU_RAW, MAVLINK_RAW, MODEM_TX, OCULUS_RAW, robot_topic
from onboard_auv.cfar import cfar_detect, contacts
from onboard_auv.config import AuvConfig
from onboard_auv.ekf import AuvEkf
from onboard_auv.nav_inputs import dvl_velocity, imu_attitude
from protocol.config import FrameConfig
from protocol.contacts import encode_contacts, warm_up
from protocol.errors import WaterlineError
from protocol.frames import fragment, initial_sequence
from protocol.geometry import wrap_angle
from protocol.heading import CompassGyroHeading
from protocol.keyframes import KeyframeSelector
from protocol.message import KeyframeMessage, SonarGeometry, canonical_covariance, encode_message
from protocol.trajectory import Trajectory

log = logging.getLogger(__name__)
LOCK_WARN_S = 1.0  # a bottom-lock outage this long is warned of; shorter ones are counted only


@dataclass(frozen=True, slots=True)
class Keyframe:
    """A keyframe as the AUV sent it: its message, contact count, encoded size and frame count."""

    message: KeyframeMessage
    n_contacts: int
    message_bytes: int
    frames: int


@dataclass(slots=True)
class AuvStats:
    """What the AUV half counted."""

    units: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    dvl_invalid: int = 0
    dvl_lock_losses: int = 0  # valid -> invalid bottom-track transitions
    dvl_longest_outage_s: float = 0.0  # longest run without bottom lock (closed runs)
    imu_yaw_jumps: int = 0  # heading steps above ``yaw_jump_rad`` between consecutive IMU samples
    blank_pings: int = 0  # pings whose image is all zeros
    keyframes: int = 0
    keyframes_without_sonar: int = 0
    frames_sent: int = 0
    bytes_sent: int = 0
    contacts: int = 0
    timings_ms: dict[str, list[float]] = field(default_factory=dict)

    def count(self, key: str, ok: bool) -> None:
        d = self.units if ok else self.rejected
        d[key] = d.get(key, 0) + 1

    def timed(self, key: str, ms: float) -> None:
        self.timings_ms.setdefault(key, []).append(ms)


@dataclass(frozen=True, slots=True)
class _Ping:
    t: float
    ping: oculus.OculusPing


class AuvPipeline:
    """One AUV: ``process(RawMessage) -> list[RawMessage]`` of ``/<robot>/modem/tx`` frames."""

    def __init__(self, robot: str, robot_id: int, info: RobotInfo, cfg: AuvConfig, frame_cfg: FrameConfig) -> None:
        self.robot = robot
        self.robot_id = robot_id
        self.cfg = cfg
        self.frame_cfg = frame_cfg
        self.dvl_extrinsic = info.extrinsic(robot, "dvl")
        self.imu_extrinsic = info.extrinsic(robot, "imu")
        self.sonar_extrinsic = info.extrinsic(robot, "oculus")
        self.ekf = AuvEkf(cfg.ekf, dvl_extrinsic=self.dvl_extrinsic, depth_extrinsic=info.extrinsic(robot, "depth"))
        h = cfg.heading
        self.heading = (
            None if h.compass_time_constant_s is None else CompassGyroHeading(h.compass_time_constant_s, h.gyro_max_gap_s)
        )
        self._last_geometry: SonarGeometry | None = None
        self.selector = KeyframeSelector(cfg.keyframes)
        self.pings: deque[_Ping] = deque(maxlen=cfg.ping_buffer)
        self.stats = AuvStats()
        self.keyframes: list[Keyframe] = []
        self._seq: int | None = None  # from the first keyframe's time, so it stays ahead across reboots
        self._lock_lost_at: float | None = None
        self._lock_warned = False
        self._last_yaw: float | None = None
        self._blank_run = 0
        self._tx_topic = robot_topic(robot, MODEM_TX)
        warm_up()  # the contact coder compiled before the first keyframe

    def process(self, msg: RawMessage) -> list[RawMessage]:
        """Consume one raw unit of this robot; return the modem frames it caused."""
        t = msg.log_time * 1e-9
        channel = msg.channel
        if channel == DVL_RAW:
            return self._dvl(t, msg.data)
        if channel == IMU_RAW:
            self._imu(t, msg.data)
        elif channel == MAVLINK_RAW:
            self._depth(t, msg.data)
        elif channel == OCULUS_RAW:
            self._sonar(t, msg.data)
        return []

    def finish(self) -> None:
        """End of input: every keyframe was sent as it was made, nothing is buffered."""

    def trajectory(self) -> Trajectory:
        """The dead reckoning of every keyframe sent so far (own frame, z up, stamps in host receive time): the
        AUV's trajectory whenever nothing merges."""
        poses = np.array([k.message.pose for k in self.keyframes], dtype=np.float64).reshape(-1, 6)
        return Trajectory(
            np.array([k.message.stamp for k in self.keyframes], dtype=np.float64),
            poses[:, :3].copy(),
            poses[:, 5].copy(),
            np.array([k.message.keyframe_index for k in self.keyframes], dtype=np.int64),
        )

    def _dvl(self, t: float, data: bytes) -> list[RawMessage]:
        d = dvl_velocity(data, self.cfg.ekf.water_sound_speed_mps)
        self.stats.count("dvl", d is not None)
        if d is None:
            return []
        self._track_lock(t, d.valid)
        self.ekf.update_dvl(t, d.vel_dvl_mps, d.valid)
        return self._maybe_keyframe(t)

    def _track_lock(self, t: float, valid: bool) -> None:
        """Count bottom-lock losses and their durations; warn of an outage once it lasts ``LOCK_WARN_S`` (the
        pings lost next to structures and over steep seabed are only counted) and when lock comes back."""
        st = self.stats
        if not valid:
            st.dvl_invalid += 1
            if self._lock_lost_at is None:
                self._lock_lost_at, self._lock_warned = t, False
                st.dvl_lock_losses += 1
                log.debug("%s: DVL lost bottom lock at t=%.3f", self.robot, t)
            elif not self._lock_warned and t - self._lock_lost_at >= LOCK_WARN_S:
                self._lock_warned = True
                log.warning(
                    "%s: DVL lost bottom lock at t=%.3f; dead reckoning on the IMU and depth only", self.robot, self._lock_lost_at
                )
        elif self._lock_lost_at is not None:
            outage = t - self._lock_lost_at
            st.dvl_longest_outage_s = max(st.dvl_longest_outage_s, outage)
            self._lock_lost_at = None
            (log.warning if self._lock_warned else log.debug)(
                "%s: DVL regained bottom lock at t=%.3f after %.1f s", self.robot, t, outage
            )

    def _imu(self, t: float, data: bytes) -> None:
        body = imu_attitude(data, self.imu_extrinsic)
        self.stats.count("imu", body is not None)
        if body is None:
            return
        if self._last_yaw is not None and abs(float(wrap_angle(body.yaw - self._last_yaw))) > self.cfg.yaw_jump_rad:
            self.stats.imu_yaw_jumps += 1
            if self.heading is not None:
                self.heading.restart()  # followed, as the compass alone would be
            log.warning(
                "%s: IMU heading jumped by %.1f deg at t=%.3f",
                self.robot,
                float(np.degrees(wrap_angle(body.yaw - self._last_yaw))),
                t,
            )
        self._last_yaw = body.yaw
        yaw = body.yaw if self.heading is None else self.heading.update(t, body.roll, body.pitch, body.yaw, body.angular_rate)
        self.ekf.update_attitude(t, body.roll, body.pitch, yaw, body.angular_rate)

    def _depth(self, t: float, data: bytes) -> None:
        try:
            reading = mavlink_depth.depth_from_frame(data, self.cfg.depth)
        except WaterlineError:
            self.stats.count("mavlink", False)
            return
        if reading is None:
            return  # other MAVLink traffic is not the depth sensor's
        self.stats.count("depth", True)
        self.ekf.update_depth(t, reading.depth_m)

    def _sonar(self, t: float, data: bytes) -> None:
        ping = oculus.decode_message(data)
        if not isinstance(ping, oculus.OculusPing):
            self.stats.count("oculus", False)
            return
        self.stats.count("oculus", True)
        if not ping.image.any():
            self.stats.blank_pings += 1
            if self._blank_run == 0:
                log.warning(
                    "%s: blank sonar ping at t=%.3f (all-zero image): no contacts until the sonar returns data", self.robot, t
                )
            self._blank_run += 1
        elif self._blank_run:
            log.warning("%s: sonar data back at t=%.3f after %d blank pings", self.robot, t, self._blank_run)
            self._blank_run = 0
        self.pings.append(_Ping(t, ping))

    def _maybe_keyframe(self, t: float) -> list[RawMessage]:
        if not self.ekf.ready:
            return []  # no keyframe on a pose the EKF has not fixed yet
        x, y, z, roll, pitch, yaw = self.ekf.pose()
        if not self.selector.offer(t, (x, y, yaw)):
            return []
        return self._send_keyframe(t, (x, y, z, roll, pitch, yaw))

    def _nearest_ping(self, t: float) -> _Ping | None:
        best = min(self.pings, key=lambda p: abs(p.t - t), default=None)
        if best is None or abs(best.t - t) > self.cfg.max_ping_dt:
            return None
        return best

    def _send_keyframe(self, t: float, pose: tuple[float, float, float, float, float, float]) -> list[RawMessage]:
        t0 = time.perf_counter()
        p = self._nearest_ping(t)
        if p is None:
            self.stats.keyframes_without_sonar += 1
            cells = np.zeros((0, 2), dtype=np.int64)
            geometry = self._last_geometry or SonarGeometry((0.0,), 1.0, 0, self.sonar_extrinsic)
        else:
            cells = contacts(cfar_detect(p.ping.image, self.cfg.cfar))
            geometry = SonarGeometry(
                tuple(p.ping.bearings_rad.tolist()), p.ping.range_resolution, p.ping.n_ranges, self.sonar_extrinsic
            )
            if geometry == self._last_geometry:
                geometry = self._last_geometry  # one shared bearing table while the sonar's setup stays the same
            self._last_geometry = geometry
        shape = (max(geometry.n_ranges, 1), geometry.n_beams)
        t1 = time.perf_counter()
        blob = encode_contacts(cells, shape)
        msg = KeyframeMessage(
            robot_id=self.robot_id,
            keyframe_index=len(self.keyframes),
            stamp=t,
            pose=pose,
            covariance=canonical_covariance(self.ekf.covariance_xy_yaw()),
            contacts=blob,
            sonar=geometry,
        )
        payload = encode_message(msg)
        seq = initial_sequence(t) if self._seq is None else self._seq
        frames = fragment(payload, self.robot_id, seq, self.frame_cfg) * self.frame_cfg.repeats
        self._seq = (seq + 1) & 0xFFFFFFFF
        t2 = time.perf_counter()
        self.stats.timed("cfar", (t1 - t0) * 1e3)
        self.stats.timed("compress_frame", (t2 - t1) * 1e3)
        self.stats.keyframes += 1
        self.stats.contacts += len(cells)
        self.stats.frames_sent += len(frames)
        self.stats.bytes_sent += sum(len(f) for f in frames)
        self.keyframes.append(Keyframe(msg, len(cells), len(payload), len(frames)))
        t_ns = int(round(t * 1e9))
        return [RawMessage(self._tx_topic, f, t_ns) for f in frames]
