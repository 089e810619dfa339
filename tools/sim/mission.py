"""A whole simulated mission: world, trajectories, and every sensor's measurements as time-ordered events.

``simulate`` yields :class:`SimEvent` in receive-time order (mission seconds; t = 0 is
``cfg.start_time_unix``). Each stream has its own random generator derived from the seed, so a mission
is deterministic and one stream does not change when another is configured differently.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocol.errors import ConfigError
from protocol.geometry import Extrinsic
from tools.clocks import ClockModel, RobotClock
from tools.sim.config import SimConfig
from tools.sim.lidar import BeamModel, LidarPacket, lidar_packets, velodyne_beam_model
from tools.sim.nav_sensors import (
    DepthMeasurement,
    DvlMeasurement,
    ImuMeasurement,
    depth_measurements,
    dvl_measurements,
    episodes,
    imu_measurements,
)
from tools.sim.sonar import SonarPing, sonar_pings
from tools.sim.stream_process import can_fork_children, in_process
from tools.sim.trajectory import Trajectory, auv_trajectory, check_clearance, usv_trajectory
from tools.sim.world import World
from tools.sim.worlds import build_world

Sensor = Literal["velodyne", "oculus", "dvl", "imu", "depth", "ground_truth"]
STREAMS: dict[str, tuple[str, ...]] = {"usv": ("velodyne", "imu"), "auv": ("oculus", "dvl", "imu", "depth")}
_CHUNK_S = 10.0  # navigation sensors are rendered this many seconds at a time
_OWN_PROCESS_BATCH = {"velodyne": 600, "oculus": 10}  # the heavy streams (sim.parallel_streams): events per batch


@dataclass(frozen=True, slots=True)
class GroundTruthSample:
    """Body pose at t: xyz (3,), rpy (3,) roll, pitch, yaw (rad) in the world frame."""

    t: float
    xyz: np.ndarray
    rpy: np.ndarray

    def quat_xyzw(self) -> np.ndarray:
        r, p, y = self.rpy / 2
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        return np.array(
            [sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy]
        )


Measurement = LidarPacket | SonarPing | DvlMeasurement | ImuMeasurement | DepthMeasurement | GroundTruthSample


@dataclass(frozen=True, slots=True)
class SimEvent:
    """A measurement of `robot`'s `sensor` held for t_sensor, received by the host at t (mission seconds)."""

    t: float
    robot: str
    sensor: Sensor
    t_sensor: float
    data: Measurement


@dataclass(frozen=True)
class MissionInfo:
    """Roles, extrinsics (``<robot>.<sensor>``), world, ground-truth trajectories and robot clocks of a mission
    (the reference clock reads ``start_time_unix`` at mission t = 0)."""

    env: str
    seed: int
    robots: dict[str, str]
    extrinsics: dict[str, Extrinsic]
    world: World
    trajectories: dict[str, Trajectory]
    start_time_unix: float
    clocks: ClockModel

    def robot_time_s(self, robot: str, t: float) -> float:
        """UNIX time on the robot's clock at mission time t (reference)."""
        return self.clocks.to_robot(robot, self.start_time_unix + t)


def mission_info(env: str, seed: int, n_auvs: int, cfg: SimConfig = SimConfig()) -> MissionInfo:
    """Build the world and the robots' trajectories (routes checked against the structures)."""
    if n_auvs < 0:
        raise ConfigError(f"n_auvs must be >= 0, got {n_auvs}")
    world = build_world(env, seed, cfg.field)
    rng = np.random.default_rng([seed, 100])
    m = cfg.motion
    trajs = {"usv": usv_trajectory(world, rng, m)}
    check_clearance(world, trajs["usv"], (-0.5, 2.5), m.clearance_m)
    for i in range(n_auvs):
        t = auv_trajectory(world, i, rng, m)
        check_clearance(world, t, (-m.auv_depth_m[1] - 0.5, -m.auv_depth_m[0] + 0.5), m.clearance_m)
        trajs[t.robot] = t
    e = cfg.extrinsics
    ext = {"usv.velodyne": Extrinsic.parse(e.usv_velodyne), "usv.imu": Extrinsic.parse(e.usv_imu)}
    for r in trajs:
        if r != "usv":
            ext |= {
                f"{r}.oculus": Extrinsic.parse(e.auv_oculus),
                f"{r}.dvl": Extrinsic.parse(e.auv_dvl),
                f"{r}.imu": Extrinsic.parse(e.auv_imu),
                f"{r}.depth": Extrinsic.parse(e.auv_depth),
            }
    robots = {r: ("usv" if r == "usv" else "auv") for r in trajs}
    return MissionInfo(env, seed, robots, ext, world, trajs, cfg.start_time_unix, robot_clocks(seed, list(trajs), cfg))


def robot_clocks(seed: int, robots: list[str], cfg: SimConfig) -> ClockModel:
    """Each robot's clock: in the field an offset and a drift uniform within ``clocks``' bounds, else the
    reference clock itself."""
    if not cfg.field:
        return ClockModel(cfg.start_time_unix)
    rng = np.random.default_rng([seed, 300])
    c = cfg.clocks
    return ClockModel(
        cfg.start_time_unix,
        {
            r: RobotClock(
                float(rng.uniform(-c.max_offset_s, c.max_offset_s)), float(rng.uniform(-c.max_drift_ppm, c.max_drift_ppm))
            )
            for r in robots
        },
    )


def _receive(rng: np.random.Generator, t_sensor: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """Host receive times: sensor time + latency with exponential jitter, kept increasing within a stream."""
    lat = cfg.latency.base_ms * 1e-3 + rng.exponential(cfg.latency.jitter_ms * 1e-3, len(t_sensor))
    return t_sensor + lat


def _sample_times(rate_hz: float, duration_s: float, offset: float) -> np.ndarray:
    return offset + np.arange(0.0, duration_s - offset, 1.0 / rate_hz)


def dvl_scale_error(seed: int, robot_index: int, cfg: SimConfig) -> float:
    """The DVL's scale error of the robot: ``dvl.scale_error``, or in the field a magnitude drawn from
    ``field_nav.dvl_scale_error`` with a random sign."""
    if not cfg.field:
        return cfg.dvl.scale_error
    rng = np.random.default_rng([seed, robot_index, 77])
    return float(rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.field_nav.dvl_scale_error))


def _stream(
    info: MissionInfo, robot: str, sensor: str, duration_s: float, cfg: SimConfig, beams: BeamModel | None
) -> Iterator[SimEvent]:
    """One sensor's events in receive order (receive times monotonic within the stream)."""
    idx = list(info.trajectories).index(robot)
    rng = np.random.default_rng([info.seed, idx, ("velodyne", "oculus", "dvl", "imu", "depth", "ground_truth").index(sensor)])
    lat_rng = np.random.default_rng([info.seed, idx, 99, len(sensor)])
    traj, world = info.trajectories[robot], info.world
    ext = info.extrinsics.get(f"{robot}.{sensor}", Extrinsic())
    last = -np.inf

    def emit(ts: np.ndarray, items: list) -> Iterator[SimEvent]:
        nonlocal last
        rx = np.maximum.accumulate(np.maximum(_receive(lat_rng, ts, cfg), last + 1e-7)) if sensor != "ground_truth" else ts
        for t_rx, t_s, item in zip(rx, ts, items, strict=True):
            yield SimEvent(float(t_rx), robot, sensor, float(t_s), item)  # type: ignore[arg-type]
        if len(rx):
            last = float(rx[-1])

    if sensor == "velodyne":
        model = beams if beams is not None else velodyne_beam_model()
        az0 = float(rng.uniform(0, 360))
        batch: list[LidarPacket] = []
        for pkt in lidar_packets(world, traj, ext, model, 0.0, duration_s, cfg.lidar, rng, az0):
            batch.append(pkt)
            if len(batch) == cfg.lidar.packets_per_batch:
                yield from emit(np.array([p.t for p in batch]), batch)
                batch = []
        yield from emit(np.array([p.t for p in batch]), batch)
        return
    if sensor == "oculus":
        times = _sample_times(cfg.sonar.ping_rate_hz, duration_s, float(rng.uniform(0, 1 / cfg.sonar.ping_rate_hz)))
        for i in range(len(times)):
            yield from emit(times[i : i + 1], sonar_pings(world, traj, ext, times[i : i + 1], cfg.sonar, rng, i + 1))
        return
    rate = {"dvl": cfg.dvl.rate_hz, "imu": cfg.imu.rate_hz, "depth": cfg.depth.rate_hz, "ground_truth": cfg.ground_truth_rate_hz}[
        sensor
    ]
    times = _sample_times(rate, duration_s, 0.0 if sensor == "ground_truth" else float(rng.uniform(0, 1 / rate)))
    dropouts = episodes(rng, cfg.dvl.dropout_rate_per_s, cfg.dvl.dropout_duration_s, duration_s) if sensor == "dvl" else None
    field = cfg.field_nav if cfg.field else None
    if sensor == "imu":  # one call: the yaw bias is a random walk over the whole mission
        yield from emit(times, imu_measurements(world, traj, ext, times, cfg.imu, rng, field))
        return
    scale_error = dvl_scale_error(info.seed, idx, cfg)
    for c0 in np.arange(0.0, duration_s, _CHUNK_S):
        ts = times[(times >= c0) & (times < c0 + _CHUNK_S)]
        if sensor == "dvl":
            items: list = dvl_measurements(world, traj, ext, ts, cfg.dvl, rng, dropouts, scale_error, field)
        elif sensor == "depth":
            items = depth_measurements(traj, ext, ts, cfg.depth, rng)
        else:
            p = traj.pose(ts)
            items = [GroundTruthSample(float(t), p.xyz[i], p.rpy[i]) for i, t in enumerate(ts)]
        yield from emit(ts, items)


def simulate(
    env: str,
    seed: int,
    duration_s: float,
    n_auvs: int,
    cfg: SimConfig = SimConfig(),
    beams: BeamModel | None = None,
    info: MissionInfo | None = None,
) -> Iterator[SimEvent]:
    """Every sensor event and ground-truth sample of the mission, in the order of their receive times on
    their robots' own clocks (as a merged recording's log times run).

    `beams` is the LiDAR beam model (default: the VLP-32C calibration from ``drivers.velodyne``). With
    ``cfg.parallel_streams`` the LiDAR (with the default beam model) and each sonar render in their own processes;
    the events are the same.
    """
    info = info or mission_info(env, seed, n_auvs, cfg)
    parallel = cfg.parallel_streams and can_fork_children()
    streams = [
        in_process(_stream, args, f"{robot}.{sensor}", _OWN_PROCESS_BATCH[sensor])
        if parallel and sensor in _OWN_PROCESS_BATCH and (sensor != "velodyne" or beams is None)  # a default beam model
        else _stream(*args)
        for robot, role in info.robots.items()
        for sensor in (*STREAMS[role], "ground_truth")
        for args in [(info, robot, sensor, duration_s, cfg, beams)]
    ]
    if not info.clocks.clocks:
        yield from heapq.merge(*streams, key=lambda e: e.t)
        return
    yield from heapq.merge(*streams, key=lambda e: info.robot_time_s(e.robot, e.t))
