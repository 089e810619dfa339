"""Simulated measurements to wire bytes, through the real drivers' encoders, as recording units.

Each :class:`SimEvent` becomes one :class:`RawMessage` on its contract topic (RECORDING.md) with
log_time = host receive time; ground-truth samples become :class:`GroundTruth` records for the recorder.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from drivers.source import RawMessage
from tools.sim.lidar import LidarPacket
from tools.sim.mission import GroundTruthSample, MissionInfo, SimEvent
from tools.sim.nav_sensors import DepthMeasurement, DvlMeasurement, ImuMeasurement
from tools.sim.sonar import SonarPing

TOPICS = {"velodyne": "velodyne/packets", "oculus": "oculus/raw", "dvl": "dvl/raw", "imu": "imu/raw",
          "depth": "mavlink/raw"}
BOOT_OFFSET_S = 120.0  # the sensors were powered this long before mission t = 0


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """Arguments of ``Recorder.write_ground_truth``."""

    robot: str
    t_ns: int
    xyz: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


def _encode(ev: SimEvent, t0_unix: float, seq: dict[str, int]) -> bytes:
    from drivers import mavlink_depth, nortek, oculus, vectornav, velodyne

    d = ev.data
    stamp = t0_unix + ev.t_sensor
    if isinstance(d, LidarPacket):
        calib = velodyne.default_calibration()
        raw = np.rint(d.distances_m / calib.distance_resolution).astype(np.uint16)
        return velodyne.encode_packet(np.rint(d.azimuths_deg * 100).astype(np.int64) % 36000, raw, d.reflectivity,
                                      int(round((stamp % 3600.0) * 1e6)) % 3_600_000_000, return_mode=0x37,
                                      product=0x28)
    if isinstance(d, SonarPing):
        heading, pitch, roll = d.attitude_deg
        return oculus.encode_simple_ping(d.image, d.bearings_rad, d.range_resolution, ping_id=d.ping_id, version=2,
                                         range_m=d.range_m, gain_percent=d.gain_percent, frequency=d.frequency_hz,
                                         master_mode=1, speed_of_sound=d.speed_of_sound, ping_start_time=ev.t_sensor + BOOT_OFFSET_S,
                                         heading=heading, pitch=pitch, roll=roll)
    if isinstance(d, DvlMeasurement):
        return nortek.encode_df21(serial=d.serial, stamp_unix=stamp, vel_xyz=d.vel_xyz, valid=d.valid,
                                  dist_beam=d.dist_beam, fom=d.fom, sound_speed=d.sound_speed,
                                  temperature=d.temperature, pressure=d.pressure_dbar)
    if isinstance(d, ImuMeasurement):
        return vectornav.encode_binary({"common.time_startup": int(round((ev.t_sensor + BOOT_OFFSET_S) * 1e9)),
                                        "common.ypr": tuple(float(v) for v in d.ypr_deg),
                                        "common.angular_rate": tuple(float(v) for v in d.angular_rate_frd)})
    if isinstance(d, DepthMeasurement):
        key = f"{ev.robot}.mavlink"
        seq[key] = (seq.get(key, -1) + 1) % 256
        return mavlink_depth.encode_scaled_pressure2(int(round((ev.t_sensor + BOOT_OFFSET_S) * 1e3)), d.press_abs_hpa,
                                                     0.0, int(round(d.temperature_c * 100)), seq=seq[key])
    raise TypeError(f"no encoder for {type(d).__name__}")


def to_raw_messages(events: Iterable[SimEvent], info: MissionInfo) -> Iterator[RawMessage | GroundTruth]:
    """Wire-format recording units of the events, in their (receive-time) order."""
    seq: dict[str, int] = {}
    t0 = info.start_time_unix
    for ev in events:
        t_ns = int(round((t0 + ev.t) * 1e9))
        if isinstance(ev.data, GroundTruthSample):
            yield GroundTruth(ev.robot, t_ns, tuple(map(float, ev.data.xyz)), tuple(map(float, ev.data.quat_xyzw())))
        else:
            yield RawMessage(f"/{ev.robot}/{TOPICS[ev.sensor]}", _encode(ev, t0, seq), t_ns)
