"""Hand-built AUV navigation recordings: a known motion through the real DVL / VN-100 / MAVLink encoders.

The vehicle moves horizontally at constant speed with a constant roll and pitch (trimmed, not climbing) and a
constant yaw rate, at a constant depth. Every unit is stamped with its host receive time (sample time plus
latency); the clocks inside the bytes (DF21 date, VN-100 TimeStartup, MAVLink time_boot_ms) run on their own
offsets and drifts, so that a filter reading them instead of the receive time goes wrong.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from drivers import mavlink_depth, nortek, vectornav
from drivers.source import RawMessage, RobotInfo
from protocol.geometry import Extrinsic, FloatArray

T0_UNIX = 1_700_000_000.0
ROBOT = "auv1"
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
GRAVITY = 9.80665


def rotation_zyx(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rz(yaw) Ry(pitch) Rx(roll), written out independently of the package's helper."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class NavCase:
    """One hand-built run: motion, mounts, clocks, sound speed and noise."""

    name: str
    duration_s: float = 60.0
    speed_mps: float = 1.0
    yaw0_rad: float = 0.3
    yaw_rate_radps: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    depth_m: float = 4.0
    dvl: Extrinsic = field(default_factory=Extrinsic)
    imu: Extrinsic = field(default_factory=Extrinsic)
    depth_sensor: Extrinsic = field(default_factory=Extrinsic)
    dvl_hz: float = 8.0
    imu_hz: float = 40.0
    depth_hz: float = 10.0
    latency_s: float = 0.002
    dvl_clock_offset_s: float = 0.0  # the DF21 date runs this far from the host clock ...
    imu_clock_offset_s: float = 0.0  # ... VN-100 TimeStartup, MAVLink time_boot_ms likewise
    clock_drift_ppm: float = 0.0
    sound_speed_used_mps: float = 1500.0  # what the DVL computes with (and reports in DF21)
    sound_speed_water_mps: float = 1500.0  # the water's
    dvl_noise_mps: float = 0.0
    attitude_noise_rad: float = 0.0
    yaw_noise_rad: float = 0.0
    rate_noise_radps: float = 0.0
    depth_noise_m: float = 0.0
    compass_error_rad: float = 0.0  # amplitude of a slow sinusoidal heading error (a magnetic disturbance) ...
    compass_error_period_s: float = 100.0  # ... of this period
    gyro_bias_radps: float = 0.0  # on every axis of the sensor's rates
    dropouts_s: tuple[tuple[float, float], ...] = ()  # no bottom lock in these [start, end) windows
    seed: int = 0

    @property
    def info(self) -> RobotInfo:
        return RobotInfo(
            {ROBOT: "auv"}, {f"{ROBOT}.dvl": self.dvl, f"{ROBOT}.imu": self.imu, f"{ROBOT}.depth": self.depth_sensor}
        )

    # ---- truth ----------------------------------------------------------------------------------------

    def yaw(self, t: FloatArray) -> FloatArray:
        return self.yaw0_rad + self.yaw_rate_radps * t

    def position(self, t: FloatArray) -> FloatArray:
        """(N, 3) body-origin position at mission times t (s), world ENU; (0, 0, -depth) at t = 0."""
        t = np.asarray(t, dtype=np.float64)
        psi, u, r = self.yaw(t), self.speed_mps, self.yaw_rate_radps
        if r == 0.0:
            xy = u * t[:, None] * np.array([math.cos(self.yaw0_rad), math.sin(self.yaw0_rad)])
        else:
            xy = (u / r) * np.column_stack([np.sin(psi) - math.sin(self.yaw0_rad), math.cos(self.yaw0_rad) - np.cos(psi)])
        return np.column_stack([xy, np.full(len(t), -self.depth_m)])

    def _rotation(self, t: float) -> FloatArray:
        return rotation_zyx(self.roll_rad, self.pitch_rad, float(self.yaw(np.array([t]))[0]))

    def _omega_body(self, t: float) -> FloatArray:
        return self._rotation(t).T @ np.array([0.0, 0.0, self.yaw_rate_radps])

    # ---- measurements ---------------------------------------------------------------------------------

    def messages(self) -> list[RawMessage]:
        """Every unit of the run in host receive order."""
        rng = np.random.default_rng(self.seed)
        streams = [self._dvl(rng), self._imu(rng), self._depth(rng)]
        return list(heapq.merge(*streams, key=lambda m: m.log_time))

    def _times(self, rate_hz: float, phase: float) -> FloatArray:
        return np.arange(phase / rate_hz, self.duration_s, 1.0 / rate_hz)

    def _rx_ns(self, t: float) -> int:
        return round((T0_UNIX + t + self.latency_s) * 1e9)

    def _sensor_clock(self, t: float, offset_s: float) -> float:
        return t * (1.0 + self.clock_drift_ppm * 1e-6) + offset_s

    def _dvl(self, rng: np.random.Generator) -> list[RawMessage]:
        r_m, lever = self.dvl.rotation(), np.array([self.dvl.x, self.dvl.y, self.dvl.z])
        out = []
        for t in self._times(self.dvl_hz, 0.3):
            rot = self._rotation(t)
            v_world = self.speed_mps * np.array([math.cos(self.yaw(np.array([t]))[0]), math.sin(self.yaw(np.array([t]))[0]), 0.0])
            v_dvl = r_m.T @ (rot.T @ v_world + np.cross(self._omega_body(t), lever))
            v_rep = v_dvl * self.sound_speed_used_mps / self.sound_speed_water_mps + rng.normal(0.0, self.dvl_noise_mps, 3)
            lock = not any(a <= t < b for a, b in self.dropouts_s)
            data = nortek.encode_df21(
                serial=1,
                stamp_unix=T0_UNIX + self._sensor_clock(t, self.dvl_clock_offset_s),
                vel_xyz=v_rep,
                valid=lock,
                dist_beam=np.full(4, 10.0 if lock else 0.0),
                sound_speed=self.sound_speed_used_mps,
            )
            out.append(RawMessage(f"/{ROBOT}/dvl/raw", data, self._rx_ns(t)))
        return out

    def _imu(self, rng: np.random.Generator) -> list[RawMessage]:
        r_s = self.imu.rotation()
        out = []
        for t in self._times(self.imu_hz, 0.1):
            r = ENU_TO_NED @ self._rotation(t) @ r_s @ FLU_TO_FRD  # sensor FRD w.r.t. NED
            ypr = np.array([math.atan2(r[1, 0], r[0, 0]), math.asin(-r[2, 0]), math.atan2(r[2, 1], r[2, 2])])
            ypr += rng.normal(0.0, [self.yaw_noise_rad, self.attitude_noise_rad, self.attitude_noise_rad])
            ypr[0] += self.compass_error_rad * math.sin(2.0 * math.pi * t / self.compass_error_period_s)
            w = FLU_TO_FRD @ (r_s.T @ self._omega_body(t)) + rng.normal(0.0, self.rate_noise_radps, 3) + self.gyro_bias_radps
            data = vectornav.encode_binary(
                {
                    "common.time_startup": round(self._sensor_clock(t, self.imu_clock_offset_s) * 1e9),
                    "common.ypr": tuple(float(v) for v in np.degrees(ypr)),
                    "common.angular_rate": tuple(float(v) for v in w),
                }
            )
            out.append(RawMessage(f"/{ROBOT}/imu/raw", data, self._rx_ns(t)))
        return out

    def _depth(self, rng: np.random.Generator) -> list[RawMessage]:
        cfg = mavlink_depth.DepthConfig()
        lever = np.array([self.depth_sensor.x, self.depth_sensor.y, self.depth_sensor.z])
        out = []
        for i, t in enumerate(self._times(self.depth_hz, 0.6)):
            depth = self.depth_m - (self._rotation(t) @ lever)[2] + rng.normal(0.0, self.depth_noise_m)
            p_hpa = cfg.surface_pressure_hpa + cfg.fluid_density * cfg.g * depth / 100.0
            boot_ms = round(self._sensor_clock(t, self.imu_clock_offset_s) * 1e3)
            data = mavlink_depth.encode_scaled_pressure2(boot_ms, p_hpa, 0.0, 1400, seq=i % 256)
            out.append(RawMessage(f"/{ROBOT}/mavlink/raw", data, self._rx_ns(t)))
        return out
