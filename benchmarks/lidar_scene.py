"""A small ray-cast scene for LiDAR tests and benchmarks: VLP-32C packets seen from a moving sensor.

The scene is a walled basin (vertical walls, a flat floor standing for the water) with vertical cylinders
(piles) and boxes (moored hulls, pontoons). The sensor
moves at constant velocity and yaw rate; every block is cast from the pose at its firing time, through
``beam_directions``, quantised and encoded with ``encode_packets`` exactly as a sensor would send it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drivers.velodyne import (
    PACKET_SIZE,
    STRONGEST,
    VLP32C,
    VelodyneCalibration,
    beam_directions,
    encode_packets,
    firing_offsets_s,
)


def _default_piles() -> tuple[tuple[float, float, float], ...]:
    rng = np.random.default_rng(7)
    xy = rng.uniform((-22.0, -15.0), (27.0, 19.0), size=(30, 2))
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) > 4.0]
    return tuple((float(x), float(y), float(r)) for (x, y), r in zip(xy, rng.uniform(0.2, 0.8, len(xy))))


def _default_boxes() -> tuple[tuple[float, float, float, float, float, float], ...]:
    rng = np.random.default_rng(11)
    lo = np.column_stack([rng.uniform(-20, 22, 12), rng.uniform(-14, 16, 12), np.full(12, -1.5)])
    size = np.column_stack([rng.uniform(1, 4, 12), rng.uniform(1, 4, 12), rng.uniform(0.5, 4.0, 12)])
    keep = np.hypot(lo[:, 0] + size[:, 0] / 2, lo[:, 1] + size[:, 1] / 2) > 6.0
    return tuple(tuple(float(v) for v in (*a, *(a + b))) for a, b in zip(lo[keep], size[keep]))


@dataclass(frozen=True)
class Scene:
    """Walls of a basin, a floor (the water surface), vertical piles (x, y, radius) and boxes (x0 y0 z0 x1 y1 z1)."""

    walls_x: tuple[float, float] = (-25.0, 30.0)
    walls_y: tuple[float, float] = (-18.0, 22.0)
    floor_z: float = -1.5  # the sensor starts 1.5 m above it
    piles: tuple[tuple[float, float, float], ...] = _default_piles()
    boxes: tuple[tuple[float, float, float, float, float, float], ...] = _default_boxes()
    max_range: float = 100.0


def cast(scene: Scene, origin: NDArray[np.float64], direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Range along each ray (..., 3) from origins (..., 3) to the first surface; inf when nothing is hit."""
    o = np.broadcast_to(origin, direction.shape)
    best = np.full(direction.shape[:-1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, planes in ((0, scene.walls_x), (1, scene.walls_y), (2, (scene.floor_z,))):
            for p in planes:
                t = (p - o[..., axis]) / direction[..., axis]
                best = np.where((t > 1e-6) & (t < best), t, best)
        for cx, cy, r in scene.piles:
            dx, dy = o[..., 0] - cx, o[..., 1] - cy
            a = direction[..., 0] ** 2 + direction[..., 1] ** 2
            b = 2 * (dx * direction[..., 0] + dy * direction[..., 1])
            c = dx * dx + dy * dy - r * r
            disc = b * b - 4 * a * c
            t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
            best = np.where((disc >= 0) & (t > 1e-6) & (t < best), t, best)
        for box in scene.boxes:
            lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
            t1, t2 = (lo - o) / direction, (hi - o) / direction
            t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
            best = np.where((t_near <= t_far) & (t_near > 1e-6) & (t_near < best), t_near, best)
    return np.where(best <= scene.max_range, best, np.inf)


def sensor_pose(
    t: NDArray[np.float64], velocity: tuple[float, float], yaw_rate: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(positions (..., 3), yaw (...)) of the constant-velocity, constant-yaw-rate sensor at times t (s)."""
    pos = np.stack([velocity[0] * t, velocity[1] * t, np.zeros_like(t)], axis=-1)
    return pos, yaw_rate * t


def simulate_packets(
    calib: VelodyneCalibration,
    n_packets: int,
    velocity: tuple[float, float] = (1.0, 0.0),
    yaw_rate: float = 0.0,
    rpm: float = 600.0,
    scene: Scene | None = None,
    start_time_ns: int = 1_700_000_000_000_000_000,
) -> tuple[list[bytes], list[int]]:
    """VLP-32C strongest-return packets and their receive times (ns) from the moving sensor in ``scene``."""
    scene = scene or Scene()
    offsets = firing_offsets_s(VLP32C, STRONGEST)  # (12, 32)
    packet_period = 12 * 55.296e-6
    rate = rpm * 6.0  # deg/s
    t_packet = np.arange(n_packets) * packet_period
    t_block = t_packet[:, None] + offsets[None, :, 0]  # (P, 12)
    az_cdeg = np.rint(rate * t_block * 100.0) % 36000
    dirs = beam_directions(calib, (az_cdeg / 100.0).reshape(-1), rate).reshape(n_packets, 12, 32, 3)
    t_fire = t_packet[:, None, None] + offsets[None]
    pos, yaw = sensor_pose(t_fire, velocity, yaw_rate)
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.stack([c * dirs[..., 0] - s * dirs[..., 1], s * dirs[..., 0] + c * dirs[..., 1], dirs[..., 2]], axis=-1)
    r = cast(scene, pos, world)
    raw = np.where(np.isfinite(r), np.rint(np.nan_to_num(r, posinf=0.0) / calib.distance_resolution), 0)
    raw = np.clip(raw, 0, 65535).astype(np.uint16)
    refl = np.full(raw.shape, 40, np.uint8)
    ts_us = (start_time_ns // 1000 + np.rint(t_packet * 1e6)).astype(np.int64)
    buf = encode_packets(az_cdeg.astype(np.int64), raw, refl, ts_us, STRONGEST, VLP32C)
    packets = [buf[i * PACKET_SIZE : (i + 1) * PACKET_SIZE] for i in range(n_packets)]
    recv = [int(start_time_ns + round((t + packet_period) * 1e9)) for t in t_packet]
    return packets, recv
