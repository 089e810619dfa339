"""Smooth ground-truth trajectories: closed routes of straight lines and circular arcs, with attitude and depth.

The USV follows its route at ~1 m/s on the surface with wave roll, pitch and heave; AUVs follow theirs at
~0.5 m/s at 1-3 m depth with slow depth changes and a crab angle from the current. Poses are
``(x, y, z, roll, pitch, yaw)`` in the world frame (x east, y north, z up; R = Rz Ry Rx, body FLU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.errors import ConfigError
from protocol.geometry import FloatArray
from tools.sim.config import MotionConfig
from tools.sim.world import World

_FD_DT = 1e-3  # finite-difference step for velocities and rates (s)


@dataclass(frozen=True)
class LoopPath:
    """A closed path: segment k is a line (radius 0) or an arc of signed curvature 1/radius."""

    start: FloatArray  # (S, 2) start point of each segment
    heading0: FloatArray  # (S,) heading at the start of each segment
    curvature: FloatArray  # (S,) 0 for lines, +-1/R for arcs (left positive)
    cum: FloatArray  # (S + 1,) cumulative arc length

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def at(self, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Points (N, 2) and headings (N,) at arc lengths s (wrapped around the loop)."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.length)
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.heading0) - 1)
        u = s - self.cum[k]
        h0, kap = self.heading0[k], self.curvature[k]
        heading = h0 + kap * u
        safe = np.where(kap == 0, 1.0, kap)
        dx = np.where(kap == 0, u * np.cos(h0), (np.sin(heading) - np.sin(h0)) / safe)
        dy = np.where(kap == 0, u * np.sin(h0), (np.cos(h0) - np.cos(heading)) / safe)
        return self.start[k] + np.stack([dx, dy], axis=1), heading

    @classmethod
    def from_corners(cls, corners: tuple[tuple[float, float], ...], radius: float) -> LoopPath:
        """Round every corner of the closed polygon `corners` with an arc of `radius`."""
        p = np.asarray(corners, dtype=np.float64)
        n = len(p)
        d_in = p - np.roll(p, 1, axis=0)
        d_out = np.roll(p, -1, axis=0) - p
        len_in = np.linalg.norm(d_in, axis=1)
        if np.any(len_in < 1e-9):
            raise ConfigError("route has repeated corners")
        d_in /= len_in[:, None]
        d_out /= np.linalg.norm(d_out, axis=1)[:, None]
        turn = np.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0], np.einsum("ij,ij->i", d_in, d_out))
        tan_d = radius * np.tan(np.abs(turn) / 2)
        if np.any(tan_d + np.roll(tan_d, 1) > len_in + 1e-9):
            raise ConfigError(f"route corners too close for turn radius {radius} m")
        t1 = p - d_in * tan_d[:, None]  # arc start at corner i
        t2 = p + d_out * tan_d[:, None]  # arc end at corner i
        starts, headings, kappas, lengths = [], [], [], []
        for i in range(n):
            h_in = math.atan2(d_in[i, 1], d_in[i, 0])
            starts.append(t1[i]), headings.append(h_in)
            kappas.append(math.copysign(1.0 / radius, turn[i]) if abs(turn[i]) > 1e-9 else 0.0)
            lengths.append(radius * abs(turn[i]))
            j = (i + 1) % n
            starts.append(t2[i]), headings.append(math.atan2(d_out[i, 1], d_out[i, 0]))
            kappas.append(0.0), lengths.append(float(np.linalg.norm(t1[j] - t2[i])))
        return cls(np.array(starts), np.array(headings), np.array(kappas), np.concatenate([[0.0], np.cumsum(lengths)]))


@dataclass(frozen=True, slots=True)
class Poses:
    """Poses at times t: xyz (N, 3) and rpy (N, 3) (roll, pitch, yaw; radians)."""

    t: FloatArray
    xyz: FloatArray
    rpy: FloatArray

    def rotation(self) -> FloatArray:
        """(N, 3, 3) body-to-world rotations R = Rz(yaw) Ry(pitch) Rx(roll)."""
        return rotations_rpy(self.rpy)


def rotations_rpy(rpy: FloatArray) -> FloatArray:
    """Vectorised ``protocol.geometry.rotation_rpy`` over (N, 3) roll, pitch, yaw."""
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=1,
    )


@dataclass(frozen=True, slots=True)
class Wave:
    """Sum of sinusoids: sum_k amp_k sin(2 pi freq_k t + phase_k)."""

    amp: tuple[float, ...]
    freq: tuple[float, ...]
    phase: tuple[float, ...]

    def __call__(self, t: FloatArray) -> FloatArray:
        a, f, ph = (np.asarray(v)[:, None] for v in (self.amp, self.freq, self.phase))
        return (a * np.sin(2 * np.pi * f * t[None] + ph)).sum(axis=0)

    @classmethod
    def random(cls, rng: np.random.Generator, amp: float, freq: float) -> Wave:
        """A primary component at ~freq plus a weaker, slower and a faster one; |value| <= amp."""
        fr = freq * np.array([1.0, 0.63, 1.41]) * rng.uniform(0.9, 1.1, 3)
        return cls(tuple(amp * np.array([1.0, 0.4, 0.25]) / 1.65), tuple(fr), tuple(rng.uniform(0, 2 * np.pi, 3)))


@dataclass(frozen=True)
class Trajectory:
    """Ground truth of one robot: arc length s(t) along a loop, heading + crab for yaw, waves for the rest."""

    robot: str
    path: LoopPath
    speed: float
    s0: float
    speed_wave: Wave  # arc-length perturbation (m)
    z0: float
    z_wave: Wave
    roll_wave: Wave
    pitch_wave: Wave
    crab_wave: Wave
    pitch_from_climb: bool

    def pose(self, t: FloatArray | float) -> Poses:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s = self.s0 + self.speed * t + self.speed_wave(t)
        xy, heading = self.path.at(s)
        z = self.z0 + self.z_wave(t)
        pitch = self.pitch_wave(t)
        if self.pitch_from_climb:  # nose down (positive pitch in FLU) while descending
            dz = (self.z_wave(t + _FD_DT) - self.z_wave(t - _FD_DT)) / (2 * _FD_DT)
            pitch = pitch - np.arctan2(dz, self.speed)
        yaw = np.mod(heading + self.crab_wave(t) + np.pi, 2 * np.pi) - np.pi
        return Poses(t, np.column_stack([xy, z]), np.column_stack([self.roll_wave(t), pitch, yaw]))

    def velocity_world(self, t: FloatArray) -> FloatArray:
        """(N, 3) world-frame velocity."""
        t = np.asarray(t, dtype=np.float64)
        return (self.pose(t + _FD_DT).xyz - self.pose(t - _FD_DT).xyz) / (2 * _FD_DT)

    def velocity_body(self, t: FloatArray) -> FloatArray:
        """(N, 3) velocity in the body frame (FLU)."""
        r = self.pose(t).rotation()
        return np.einsum("nji,nj->ni", r, self.velocity_world(t))

    def body_rates(self, t: FloatArray) -> FloatArray:
        """(N, 3) angular velocity (p, q, r) in the body frame (FLU), rad/s."""
        t = np.asarray(t, dtype=np.float64)
        a, b, c = self.pose(t - _FD_DT).rpy, self.pose(t).rpy, self.pose(t + _FD_DT).rpy
        rate = (np.unwrap(np.stack([a, c]), axis=0)[1] - np.unwrap(np.stack([a, c]), axis=0)[0]) / (2 * _FD_DT)
        roll, pitch = b[:, 0], b[:, 1]
        dr, dp, dy = rate.T
        return np.column_stack(
            [
                dr - dy * np.sin(pitch),
                dp * np.cos(roll) + dy * np.cos(pitch) * np.sin(roll),
                -dp * np.sin(roll) + dy * np.cos(pitch) * np.cos(roll),
            ]
        )


def usv_trajectory(world: World, rng: np.random.Generator, cfg: MotionConfig) -> Trajectory:
    """The USV on the world's USV route: surface, waves."""
    path = LoopPath.from_corners(world.usv_route, 5.0)
    deg = math.radians
    return Trajectory(
        "usv",
        path,
        cfg.usv_speed_mps,
        float(rng.uniform(0, 5)),
        Wave.random(rng, 0.05 * cfg.usv_speed_mps * 20 / (2 * np.pi), 0.05),
        0.0,
        Wave.random(rng, cfg.heave_m, cfg.wave_freq_hz),
        Wave.random(rng, deg(cfg.wave_roll_deg), cfg.wave_freq_hz),
        Wave.random(rng, deg(cfg.wave_pitch_deg), cfg.wave_freq_hz),
        Wave.random(rng, deg(1.5), 0.01),
        pitch_from_climb=False,
    )


def auv_trajectory(world: World, index: int, rng: np.random.Generator, cfg: MotionConfig) -> Trajectory:
    """AUV number `index` (0-based) on route index % n_routes, starting at its own point of the loop."""
    routes = world.auv_routes
    path = LoopPath.from_corners(routes[index % len(routes)], 3.5)
    lap = index // len(routes)
    deg = math.radians
    depth = float(rng.uniform(*cfg.auv_depth_m))
    wander = min(cfg.auv_depth_wander_m, depth - cfg.auv_depth_m[0] + 0.05, cfg.auv_depth_m[1] - depth + 0.05)
    return Trajectory(
        f"auv{index + 1}",
        path,
        cfg.auv_speed_mps,
        path.length * (0.37 * lap + 0.3 * (index % len(routes)) + rng.uniform(0, 0.1)),
        Wave.random(rng, 0.05 * cfg.auv_speed_mps * 30 / (2 * np.pi), 1 / 30),
        -depth,
        Wave.random(rng, max(wander, 0.0), 1 / 90),
        Wave.random(rng, deg(cfg.auv_attitude_wobble_deg), 0.1),
        Wave.random(rng, deg(cfg.auv_attitude_wobble_deg), 0.08),
        Wave.random(rng, deg(4.0), 1 / 60),
        pitch_from_climb=True,
    )


def clearance(world: World, traj: Trajectory, z_band: tuple[float, float], step_m: float = 0.5) -> float:
    """Smallest horizontal distance from the whole loop to any static structure overlapping z_band."""
    s = np.arange(0.0, traj.path.length, step_m)
    xy, _ = traj.path.at(s)
    return float(world.horizontal_distance(xy, z_band, static_only=True).min())


def check_clearance(world: World, traj: Trajectory, z_band: tuple[float, float], min_clearance: float) -> None:
    """Raise ConfigError when the route passes closer than min_clearance to a structure it could hit."""
    c = clearance(world, traj, z_band)
    if c < min_clearance:
        raise ConfigError(f"{world.name}: {traj.robot} route passes {c:.2f} m from a structure (< {min_clearance} m)")
