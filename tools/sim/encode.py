"""Simulated measurements to wire bytes, through the real drivers' encoders, as recording units.

Each :class:`SimEvent` becomes one :class:`RawMessage` on its contract topic (docs/RECORDING.md) with
log_time = host receive time; ground-truth samples become :class:`GroundTruth` records for the recorder.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from drivers.source import RawMessage
from drivers.topics import SENSOR_CHANNEL, robot_topic
from tools.sim.lidar import LidarPacket
from tools.sim.mission import GroundTruthSample, MissionInfo, SimEvent
from tools.sim.nav_sensors import DepthMeasurement, DvlMeasurement, ImuMeasurement
from tools.sim.sonar import SonarPing

BOOT_OFFSET_S = 120.0  # the sensors were powered this long before mission t = 0


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """Arguments of ``Recorder.write_ground_truth``."""

    robot: str
    t_ns: int
    xyz: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float]


_CHUNK_EVENTS = 4096  # events encoded together (the LiDAR packets of a chunk in one vectorised call)


@functools.cache
def _distance_resolution() -> float:
    from drivers import velodyne  # the bundled calibration is parsed once, not per packet

    return velodyne.default_calibration().distance_resolution


def _encode_lidar(events: list[SimEvent], info: MissionInfo) -> list[bytes]:
    """Wire bytes of LiDAR packet events, encoded in one ``velodyne.encode_packets`` call (the packets'
    top-of-hour stamps on the robot's clock)."""
    from drivers import velodyne

    if not events:
        return []
    az = np.stack([ev.data.azimuths_deg for ev in events])  # type: ignore[union-attr]
    dist = np.stack([ev.data.distances_m for ev in events])  # type: ignore[union-attr]
    refl = np.stack([ev.data.reflectivity for ev in events])  # type: ignore[union-attr]
    stamp = np.array([info.robot_time_s(ev.robot, ev.t_sensor) for ev in events])
    ts_us = np.array([int(round((s % 3600.0) * 1e6)) % 3_600_000_000 for s in stamp.tolist()], dtype=np.int64)
    raw = np.rint(dist / _distance_resolution()).astype(np.uint16)
    data = velodyne.encode_packets(np.rint(az * 100).astype(np.int64) % 36000, raw, refl, ts_us, return_mode=0x37, product=0x28)
    size = len(data) // len(events)
    return [data[i * size : (i + 1) * size] for i in range(len(events))]


def _encode(ev: SimEvent, info: MissionInfo, seq: dict[str, int]) -> bytes:
    from drivers import mavlink_depth, nortek, oculus, vectornav

    d = ev.data
    stamp = info.robot_time_s(ev.robot, ev.t_sensor)
    if isinstance(d, SonarPing):
        heading, pitch, roll = d.attitude_deg
        return oculus.encode_simple_ping(
            d.image,
            d.bearings_rad,
            d.range_resolution,
            ping_id=d.ping_id,
            version=2,
            range_m=d.range_m,
            gain_percent=d.gain_percent,
            frequency=d.frequency_hz,
            master_mode=1,
            speed_of_sound=d.speed_of_sound,
            ping_start_time=ev.t_sensor + BOOT_OFFSET_S,
            heading=heading,
            pitch=pitch,
            roll=roll,
        )
    if isinstance(d, DvlMeasurement):
        return nortek.encode_df21(
            serial=d.serial,
            stamp_unix=stamp,
            vel_xyz=d.vel_xyz,
            valid=d.valid,
            dist_beam=d.dist_beam,
            fom=d.fom,
            sound_speed=d.sound_speed,
            temperature=d.temperature,
            pressure=d.pressure_dbar,
        )
    if isinstance(d, ImuMeasurement):
        return vectornav.encode_binary(
            {
                "common.time_startup": int(round((ev.t_sensor + BOOT_OFFSET_S) * 1e9)),
                "common.ypr": tuple(float(v) for v in d.ypr_deg),
                "common.angular_rate": tuple(float(v) for v in d.angular_rate_frd),
            }
        )
    if isinstance(d, DepthMeasurement):
        key = f"{ev.robot}.mavlink"
        seq[key] = (seq.get(key, -1) + 1) % 256
        return mavlink_depth.encode_scaled_pressure2(
            int(round((ev.t_sensor + BOOT_OFFSET_S) * 1e3)), d.press_abs_hpa, 0.0, int(round(d.temperature_c * 100)), seq=seq[key]
        )
    raise TypeError(f"no encoder for {type(d).__name__}")


def to_raw_messages(events: Iterable[SimEvent], info: MissionInfo) -> Iterator[RawMessage | GroundTruth]:
    """Wire-format recording units of the events, in their order; log times on each robot's own clock."""
    seq: dict[str, int] = {}
    it = iter(events)
    while chunk := list(itertools.islice(it, _CHUNK_EVENTS)):
        lidar = [ev for ev in chunk if isinstance(ev.data, LidarPacket)]
        lidar_bytes = iter(_encode_lidar(lidar, info))
        for ev in chunk:
            t_ns = int(round(info.robot_time_s(ev.robot, ev.t) * 1e9))
            if isinstance(ev.data, GroundTruthSample):
                yield GroundTruth(ev.robot, t_ns, tuple(map(float, ev.data.xyz)), tuple(map(float, ev.data.quat_xyzw())))
                continue
            data = next(lidar_bytes) if isinstance(ev.data, LidarPacket) else _encode(ev, info, seq)
            yield RawMessage(robot_topic(ev.robot, SENSOR_CHANNEL[ev.sensor]), data, t_ns)
