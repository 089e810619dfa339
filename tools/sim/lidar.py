"""VLP-32C physics: per-firing rays from the moving sensor, first hits, range noise, water-surface mirrors.

Rays that reach the water surface (z = 0) before any structure mostly return nothing; a fraction
reflect specularly and return the structure they then hit, at the total path length along the original
beam, i.e. a mirrored point below the waterline.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from protocol.geometry import Extrinsic, FloatArray
from tools.sim.config import LidarSimConfig
from tools.sim.trajectory import Trajectory
from tools.sim.world import World, plane_distance

BLOCKS, LASERS = 12, 32
PACKET_PERIOD_S = 12 * 55.296e-6  # single return mode


@dataclass(frozen=True)
class BeamModel:
    """Unit ray directions (sensor frame, x forward, y left, z up) and firing times of the sensor's lasers.

    ``directions(azimuth_deg (B,), azimuth_rate_deg_per_s) -> (B, 32, 3)``; ``firing_offsets_s`` (12, 32) from
    the packet's first firing.
    """

    directions: Callable[[FloatArray, float], FloatArray]
    firing_offsets_s: FloatArray


def velodyne_beam_model() -> BeamModel:
    """The VLP-32C's factory calibration, strongest return, from ``drivers.velodyne``."""
    from drivers import velodyne  # the driver owns the calibration and timing tables

    calib = velodyne.default_calibration()
    return BeamModel(
        lambda az, rate: velodyne.beam_directions(calib, az, rate),
        np.asarray(velodyne.firing_offsets_s(0x28, 0x37), dtype=np.float64),
    )


@dataclass(frozen=True, slots=True)
class LidarPacket:
    """One data packet's worth of measurements: t = mission time of its first firing (s)."""

    t: float
    azimuths_deg: FloatArray  # (12,)
    distances_m: FloatArray  # (12, 32), 0 = no return
    reflectivity: NDArray[np.uint8]  # (12, 32)


def render_rays(
    world: World, origins: FloatArray, dirs: FloatArray, times: FloatArray, cfg: LidarSimConfig, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """Measured distance (0 = no return) and reflectivity (0-255) of each ray (world-frame origins/dirs)."""
    n = origins.shape[0]
    s_water = plane_distance(origins, dirs, 0.0)
    hits = world.cast(origins, dirs, times, np.minimum(cfg.max_range_m, s_water))
    arr_refl = np.array([p.reflectivity for p in world.prisms])
    dist = np.where(hits.prism >= 0, hits.s, 0.0)
    cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal, dirs))
    refl = np.where(hits.prism >= 0, arr_refl[np.maximum(hits.prism, 0)] * (0.35 + 0.65 * cos_inc), 0.0)

    mirror = np.flatnonzero(
        (hits.prism < 0) & np.isfinite(s_water) & (s_water < cfg.max_range_m) & (rng.random(n) < cfg.water_reflection_prob)
    )
    if mirror.size:  # the reflected ray is the mirror image (z -> -z) of a ray from the mirrored sensor
        sw = s_water[mirror]
        flip = np.array([1.0, 1.0, -1.0])
        d2 = dirs[mirror] * flip
        h2 = world.cast(origins[mirror] * flip, d2, times[mirror], cfg.max_range_m, min_s=sw)
        ok = h2.prism >= 0
        m = mirror[ok]
        dist[m] = h2.s[ok]
        cos2 = np.abs(np.einsum("ij,ij->i", h2.normal[ok], d2[ok]))
        refl[m] = arr_refl[h2.prism[ok]] * (0.35 + 0.65 * cos2) * cfg.water_reflection_gain

    got = dist > 0
    dist = np.where(got, dist + rng.normal(0.0, cfg.range_noise_m, n), 0.0)
    dist = np.where((dist >= cfg.min_range_m) & (dist <= cfg.max_range_m), dist, 0.0)
    refl = np.where(dist > 0, np.clip(refl + rng.normal(0.0, cfg.intensity_noise, n), 1, 255), 0.0)
    return dist, refl


def sensor_poses(traj: Trajectory, ext: Extrinsic, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World positions (N, 3) and rotations (N, 3, 3) of a sensor mounted with `ext` at times t."""
    poses = traj.pose(t)
    r_body = poses.rotation()
    pos = poses.xyz + np.einsum("nij,j->ni", r_body, np.array([ext.x, ext.y, ext.z]))
    return pos, r_body @ ext.rotation()


def lidar_packets(
    world: World,
    traj: Trajectory,
    ext: Extrinsic,
    beams: BeamModel,
    t_start: float,
    t_end: float,
    cfg: LidarSimConfig,
    rng: np.random.Generator,
    azimuth0_deg: float = 0.0,
) -> Iterator[LidarPacket]:
    """Packets from t_start to t_end (mission seconds), rendered in batches of ``cfg.packets_per_batch``."""
    rate = 360.0 * cfg.rotation_hz
    offsets = beams.firing_offsets_s
    k0 = int(np.ceil(t_start / PACKET_PERIOD_S))
    k1 = int(np.floor(t_end / PACKET_PERIOD_S))
    for kb in range(k0, k1, cfg.packets_per_batch):
        kk = np.arange(kb, min(kb + cfg.packets_per_batch, k1))
        t_pkt = kk * PACKET_PERIOD_S
        t_block = t_pkt[:, None] + offsets[None, :, 0]  # (P, 12)
        az = np.mod(azimuth0_deg + rate * t_block, 360.0)
        d_sensor = beams.directions(az.ravel(), rate)  # (P*12, 32, 3)
        pos, rot = sensor_poses(traj, ext, t_block.ravel())
        d_world = (d_sensor @ rot.transpose(0, 2, 1)).reshape(-1, 3)  # R d per ray (batched matmul, not einsum)
        origins = np.repeat(pos, LASERS, axis=0)
        times = (t_pkt[:, None, None] + offsets[None]).reshape(-1)
        dist, refl = render_rays(world, origins, d_world, times, cfg, rng)
        dist = dist.reshape(len(kk), BLOCKS, LASERS)
        refl = np.rint(refl).astype(np.uint8).reshape(len(kk), BLOCKS, LASERS)
        for i in range(len(kk)):
            yield LidarPacket(float(t_pkt[i]), az[i], dist[i], refl[i])
