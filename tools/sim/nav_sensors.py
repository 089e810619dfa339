"""Navigation sensors: Nortek DVL bottom track, VectorNav VN-100 attitude and rates, Bar02 pressure.

Values are produced in each sensor's own conventions (DVL frame velocities, VN-100 yaw/pitch/roll of the
body w.r.t. NED with FRD rates, absolute pressure in hPa), vectorised over the sample times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.geometry import Extrinsic, FloatArray
from tools.sim.config import DepthSimConfig, DvlSimConfig, FieldNavConfig, ImuSimConfig
from tools.sim.lidar import sensor_poses
from tools.sim.trajectory import Trajectory, rotations_rpy
from tools.sim.world import World

GRAVITY = 9.80665
NORTEK_INVALID_VELOCITY = -32.768
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True, slots=True)
class DvlMeasurement:
    """One DF21 bottom-track record's physical content (velocity in the DVL frame, m/s)."""

    t: float
    vel_xyz: FloatArray  # (3,)
    valid: bool
    dist_beam: FloatArray  # (4,) metres along each beam, 0 = no bottom
    fom: float
    sound_speed: float
    temperature: float
    pressure_dbar: float
    serial: int


@dataclass(frozen=True, slots=True)
class ImuMeasurement:
    """VN-100 output: yaw, pitch, roll (deg, body w.r.t. NED) and angular rate (rad/s, body FRD)."""

    t: float
    ypr_deg: FloatArray
    angular_rate_frd: FloatArray


@dataclass(frozen=True, slots=True)
class DepthMeasurement:
    """Bar02 via SCALED_PRESSURE2: absolute pressure (hPa) and temperature (deg C)."""

    t: float
    press_abs_hpa: float
    temperature_c: float


def janus_beams(beam_angle_deg: float) -> FloatArray:
    """(4, 3) unit beam directions in the DVL frame: along +z, tilted toward +-x and +-y at 45 deg azimuths."""
    a = np.radians(beam_angle_deg)
    az = np.radians(45.0 + 90.0 * np.arange(4))
    return np.column_stack([np.sin(a) * np.cos(az), np.sin(a) * np.sin(az), np.full(4, np.cos(a))])


def episodes(rng: np.random.Generator, rate: float, duration: tuple[float, float], t_end: float) -> FloatArray:
    """(E, 2) start/end times of random episodes (Poisson arrivals, uniform durations) over [0, t_end]."""
    n = rng.poisson(rate * t_end) if rate > 0 else 0
    starts = np.sort(rng.uniform(0.0, t_end, n))
    return np.column_stack([starts, starts + rng.uniform(*duration, n)])


def in_episodes(t: FloatArray, ep: FloatArray) -> NDArray[np.bool_]:
    return ((t[:, None] >= ep[None, :, 0]) & (t[:, None] < ep[None, :, 1])).any(axis=1) if len(ep) else np.zeros(len(t), bool)


def dvl_measurements(
    world: World,
    traj: Trajectory,
    ext: Extrinsic,
    times: FloatArray,
    cfg: DvlSimConfig,
    rng: np.random.Generator,
    dropouts: FloatArray,
    scale_error: float,
    field: FieldNavConfig | None,
) -> list[DvlMeasurement]:
    """Bottom-track records at `times`; invalid during `dropouts` episodes, when a beam meets a structure
    before the seabed, or when the altitude is out of range.

    With `field` errors: beams lock on seabed clutter (``bottom`` prisms) too, but not on a seabed steeper
    than ``dvl_max_slope_deg`` under the four beams; pings next to underwater structures are lost with a
    probability decaying with distance (multipath); a few valid pings carry outlier velocities.
    """
    times = np.asarray(times, dtype=np.float64)
    n = len(times)
    lever = np.array([ext.x, ext.y, ext.z])
    v_point = traj.velocity_body(times) + np.cross(traj.body_rates(times), lever)
    r_m = ext.rotation()
    v_dvl = v_point @ r_m  # R_m^T v
    vel = v_dvl * (1.0 + scale_error) + rng.normal(0.0, cfg.noise_mps, (n, 3))

    pos, rot = sensor_poses(traj, ext, times)
    beams_w = np.einsum("nij,kj->nki", rot, janus_beams(cfg.beam_angle_deg)).reshape(-1, 3)
    origins = np.repeat(pos, 4, axis=0)
    hits = world.cast(origins, beams_w, np.repeat(times, 4), 2.0 * cfg.max_altitude_m, seabed=True)
    bottom_prism = np.array([p.bottom for p in world.prisms], dtype=bool)
    on_clutter = (
        (hits.prism >= 0) & bottom_prism[np.maximum(hits.prism, 0)]
        if len(bottom_prism)
        else np.zeros(len(hits.prism), dtype=bool)
    )
    on_bottom = ((hits.prism == -2) | (field is not None) & on_clutter).reshape(n, 4)
    dist = np.where(on_bottom, hits.s.reshape(n, 4), 0.0)
    altitude = pos[:, 2] - world.seabed_z(pos[:, :2])
    lock = (
        on_bottom.all(axis=1)
        & (altitude >= cfg.min_altitude_m)
        & (altitude <= cfg.max_altitude_m)
        & ~in_episodes(times, dropouts)
    )
    if field is not None and n:
        pts = (origins + beams_w * np.where(np.isfinite(hits.s), hits.s, 0.0)[:, None]).reshape(n, 4, 3)
        nrm = np.cross(pts[:, 2] - pts[:, 0], pts[:, 3] - pts[:, 1])
        tilt = np.degrees(np.arccos(np.clip(np.abs(nrm[:, 2]) / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12), 0.0, 1.0)))
        d_struct = world.horizontal_distance(
            pos[:, :2],
            (float(pos[:, 2].min()) - 1.0, float(pos[:, 2].max()) + 1.0),
            float(times.mean()),
            static_only=True,
            exclude_bottom=True,
        )
        multipath = rng.random(n) < field.dvl_structure_dropout_prob * np.exp(-d_struct / field.dvl_structure_dropout_range_m)
        lock &= (tilt <= field.dvl_max_slope_deg) & ~multipath
        outlier = rng.random(n) < field.dvl_outlier_prob
        vel[outlier] += rng.normal(0.0, field.dvl_outlier_mps, (int(outlier.sum()), 3))
    depth = np.maximum(-pos[:, 2], 0.0)
    out = []
    for i in range(n):
        ok = bool(lock[i])
        out.append(
            DvlMeasurement(
                float(times[i]),
                vel[i] if ok else np.full(3, NORTEK_INVALID_VELOCITY),
                ok,
                dist[i] if ok else np.zeros(4),
                cfg.noise_mps if ok else 10.0,
                cfg.sound_speed,
                cfg.temperature_c,
                float(depth[i] * 1025.0 * GRAVITY / 1e4),
                cfg.serial,
            )
        )
    return out


def enu_flu_to_ned_frd(rpy_enu: FloatArray) -> FloatArray:
    """(N, 3) VectorNav yaw, pitch, roll (rad; body FRD w.r.t. NED) from roll, pitch, yaw (body FLU w.r.t. ENU)."""
    r = ENU_TO_NED @ rotations_rpy(rpy_enu) @ FLU_TO_FRD
    yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    pitch = np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    return np.column_stack([yaw, pitch, roll])


def yaw_bias_series(rng: np.random.Generator, cfg: ImuSimConfig, times: FloatArray, walk_deg_per_sqrt_s: float) -> FloatArray:
    """Slowly drifting yaw bias (rad) at sorted times: a random walk from +-yaw_bias_deg."""
    sign = 1.0 if rng.random() < 0.5 else -1.0
    dt = np.diff(times, prepend=times[0])
    walk = np.cumsum(rng.normal(0.0, 1.0, len(times)) * np.sqrt(dt)) * np.radians(walk_deg_per_sqrt_s)
    return sign * np.radians(cfg.yaw_bias_deg) + walk


def magnetic_disturbance(
    world: World, xy: FloatArray, amplitude_deg: float, range_m: float, wavelength_m: float | None
) -> FloatArray:
    """Heading error (rad) at points xy (N, 2) from the steel structures: decays with the distance to the
    nearest one; its sign varies with position (with the direction from the origin, or, given a
    wavelength, along a pattern of that spatial period)."""
    d_steel = world.horizontal_distance(xy, (-50.0, 50.0), steel_only=True)
    if wavelength_m is None:
        pattern = np.sin(np.arctan2(xy[:, 1], xy[:, 0]) + 1.0)
    else:
        k = 2.0 * np.pi / wavelength_m
        pattern = np.sin(k * xy[:, 0] + 1.0) * np.cos(k * xy[:, 1] * 0.7)
    return np.radians(amplitude_deg) * np.exp(-d_steel / range_m) * pattern


def imu_measurements(
    world: World,
    traj: Trajectory,
    ext: Extrinsic,
    times: FloatArray,
    cfg: ImuSimConfig,
    rng: np.random.Generator,
    field: FieldNavConfig | None,
) -> list[ImuMeasurement]:
    """VN-100 samples at sorted `times`: true attitude of the sensor + yaw bias + magnetic disturbance near
    steel + noise; rates in the sensor's FRD frame. `field` errors replace the bias walk and disturbance and add a
    constant gyro bias."""
    times = np.asarray(times, dtype=np.float64)
    n = len(times)
    poses = traj.pose(times)
    r_sensor = poses.rotation() @ ext.rotation()
    yaw_e = np.arctan2(r_sensor[:, 1, 0], r_sensor[:, 0, 0])
    pitch_e = np.arcsin(np.clip(-r_sensor[:, 2, 0], -1.0, 1.0))
    roll_e = np.arctan2(r_sensor[:, 2, 1], r_sensor[:, 2, 2])
    ypr = enu_flu_to_ned_frd(np.column_stack([roll_e, pitch_e, yaw_e]))
    if field is None:
        mag = magnetic_disturbance(world, poses.xyz[:, :2], cfg.mag_disturbance_deg, cfg.mag_disturbance_range_m, None)
        walk = cfg.yaw_bias_walk_deg_per_sqrt_s
    else:
        mag = magnetic_disturbance(
            world, poses.xyz[:, :2], field.mag_disturbance_deg, field.mag_disturbance_range_m, field.mag_wavelength_m
        )
        walk = field.heading_walk_deg_per_sqrt_s
    ypr[:, 0] += yaw_bias_series(rng, cfg, times, walk) + mag + rng.normal(0.0, np.radians(cfg.yaw_noise_deg), n)
    ypr[:, 1:] += rng.normal(0.0, np.radians(cfg.attitude_noise_deg), (n, 2))
    ypr_deg = np.degrees(ypr)
    ypr_deg[:, 0] = np.mod(ypr_deg[:, 0] + 180.0, 360.0) - 180.0
    rates = (traj.body_rates(times) @ ext.rotation()) @ FLU_TO_FRD + rng.normal(0.0, cfg.rate_noise_rps, (n, 3))
    if field is not None:
        rates += rng.choice([-1.0, 1.0], 3) * field.gyro_bias_radps
    return [ImuMeasurement(float(times[i]), ypr_deg[i], rates[i]) for i in range(n)]


def depth_measurements(
    traj: Trajectory, ext: Extrinsic, times: FloatArray, cfg: DepthSimConfig, rng: np.random.Generator
) -> list[DepthMeasurement]:
    """Bar02 absolute pressure = surface + rho g depth, with depth-equivalent noise."""
    times = np.asarray(times, dtype=np.float64)
    pos, _ = sensor_poses(traj, ext, times)
    depth = -pos[:, 2] + rng.normal(0.0, cfg.noise_m, len(times))
    p = cfg.surface_pressure_hpa + cfg.water_density * GRAVITY * depth / 100.0
    return [DepthMeasurement(float(times[i]), float(p[i]), cfg.temperature_c) for i in range(len(times))]
