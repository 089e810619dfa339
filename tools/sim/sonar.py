"""Oculus M750d imaging-sonar physics: a 130 x 20 degree fan of rays, first hits, polar intensity image.

Each beam is sampled at ``elevation_samples`` elevations across the vertical aperture; each ray's first hit
(structure or seabed; the surface ends a ray with no echo) adds backscatter ~ strength * cos(incidence)^k *
vertical beam pattern into its range bin. Shadows come from keeping the first hit only; elevation is lost
because every elevation of a beam lands in the same image column. The image is then blurred by the
azimuth beam pattern and the pulse length, multiplied by correlated exponential speckle, and noise is added.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from protocol.geometry import Extrinsic, FloatArray
from tools.sim.config import SonarSimConfig
from tools.sim.lidar import sensor_poses
from tools.sim.trajectory import Trajectory
from tools.sim.world import World


@dataclass(frozen=True, slots=True)
class SonarGeometry:
    """Beam bearings (rad, positive to starboard, arcsin-spaced like the real table) and range bins."""

    bearings_rad: FloatArray
    range_resolution: float
    n_ranges: int

    @classmethod
    def from_config(cls, cfg: SonarSimConfig) -> SonarGeometry:
        half = np.radians(cfg.aperture_deg / 2)
        bearings = np.arcsin(np.linspace(-np.sin(half), np.sin(half), cfg.n_beams))
        return cls(bearings, cfg.range_resolution_m, int(round(cfg.range_m / cfg.range_resolution_m)))


@dataclass(frozen=True, slots=True)
class SonarPing:
    """One ping: image (n_ranges, n_beams) uint8 or uint16, with what the sonar reports beside it."""

    t: float
    ping_id: int
    image: NDArray[np.unsignedinteger]
    bearings_rad: FloatArray
    range_resolution: float
    range_m: float
    attitude_deg: tuple[float, float, float]  # heading, pitch, roll as the sonar's own AHRS would report
    gain_percent: float
    frequency_hz: float
    speed_of_sound: float


def fan_directions(
    geom: SonarGeometry, cfg: SonarSimConfig, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit rays (n_beams * n_elev, 3) in the sonar frame (x forward, y left, z up), their elevations, and
    the derivative of each ray direction with respect to elevation.

    Elevations are stratified across the vertical aperture with a per-ping jitter.
    """
    n_e = cfg.elevation_samples
    half = np.radians(cfg.vertical_aperture_deg / 2)
    edges = np.linspace(-half, half, n_e + 1)
    elev = edges[:-1] + (edges[1] - edges[0]) * rng.random((geom.bearings_rad.size, n_e))
    cb, sb = np.cos(geom.bearings_rad)[:, None], np.sin(geom.bearings_rad)[:, None]
    ce, se = np.cos(elev), np.sin(elev)
    d = np.stack([ce * cb, -ce * sb, se], axis=-1)
    dd = np.stack([-se * cb, se * sb, ce], axis=-1)
    return d.reshape(-1, 3), elev.ravel(), dd.reshape(-1, 3)


def render_ping(
    world: World,
    origin: FloatArray,
    rot: FloatArray,
    t: float,
    geom: SonarGeometry,
    cfg: SonarSimConfig,
    rng: np.random.Generator,
) -> NDArray[np.unsignedinteger]:
    """Polar image (n_ranges, n_beams) of the sonar at `origin` with sensor-to-world rotation `rot` at time t."""
    n_b, n_r, n_e = geom.bearings_rad.size, geom.n_ranges, cfg.elevation_samples
    d_s, elev, dd_s = fan_directions(geom, cfg, rng)
    d_w, dd_w = d_s @ rot.T, dd_s @ rot.T
    n = d_w.shape[0]
    hits = world.cast(np.broadcast_to(origin, (n, 3)), d_w, t, cfg.range_m, seabed=True, surface=True)
    structure = hits.prism >= 0
    echo = structure | (hits.prism == -2)  # structures and the seabed; the surface ends a ray silently
    strength = np.append(np.array([p.sonar_strength for p in world.prisms]) * cfg.structure_strength, cfg.seabed_strength)
    sigma = strength[np.where(structure, hits.prism, len(world.prisms))]
    k = np.where(structure, cfg.incidence_exponent, cfg.seabed_incidence_exponent)
    n_dot_d = np.einsum("ij,ij->i", hits.normal, d_w)
    pattern = np.cos(np.pi / 2 * elev / np.radians(cfg.vertical_aperture_deg)) ** 2  # -6 dB at the edges
    w = np.where(echo, sigma * np.abs(n_dot_d) ** k * pattern / n_e, 0.0)
    # spread each echo over the ranges its elevation stratum covers on the (locally planar) surface
    s = np.where(echo, hits.s, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ds_de = np.abs(s * np.einsum("ij,ij->i", hits.normal, dd_w) / n_dot_d)
    half_span = np.minimum(np.nan_to_num(ds_de, nan=0.0, posinf=0.0), 50.0) * np.radians(cfg.vertical_aperture_deg) / n_e / 2
    lo = np.floor((s - half_span) / geom.range_resolution).astype(np.int64)
    hi = np.floor((s + half_span) / geom.range_resolution).astype(np.int64) + 1
    ok = echo & (w > 0) & (lo < n_r)
    lo, hi, val = np.clip(lo[ok], 0, n_r), np.clip(hi[ok], 0, n_r), w[ok] / (hi[ok] - lo[ok])
    beam = np.repeat(np.arange(n_b), n_e)[ok]
    # accumulate beam-major (n_b, n_r): the range cumsum and both blurs then run along contiguous rows
    # (np.bincount of no echoes at all returns integers whatever the weights: keep the image float)
    diff = np.bincount(beam * (n_r + 1) + lo, weights=val, minlength=n_b * (n_r + 1)).astype(np.float64, copy=False)
    diff -= np.bincount(beam * (n_r + 1) + hi, weights=val, minlength=n_b * (n_r + 1))
    img_t = np.cumsum(diff.reshape(n_b, n_r + 1), axis=1)[:, :n_r]
    beam_step = np.degrees(np.abs(np.diff(geom.bearings_rad)).mean())
    # the image, its speckle and noise in float32: an 8- or 16-bit image needs no more
    img = np.ascontiguousarray(
        _blur(img_t.astype(np.float32), 1.0, cfg.horizontal_beamwidth_deg / 2.355 / beam_step, cv2.BORDER_CONSTANT).T
    )
    speckle = rng.standard_exponential(img.shape, dtype=np.float32)
    if cfg.speckle_smoothing > 0:
        speckle = _blur(speckle, cfg.speckle_smoothing, cfg.speckle_smoothing, cv2.BORDER_REFLECT)
        speckle /= speckle.mean()
    rayleigh = np.sqrt(2.0 * rng.standard_exponential(img.shape, dtype=np.float32)) * np.float32(cfg.noise_level)
    counts = np.float32(cfg.gain) * img * speckle + rayleigh
    full, scale = (255.0, 1.0) if cfg.bits == 8 else (65535.0, 257.0)
    return np.clip(np.rint(counts * scale), 0, full).astype(np.uint8 if cfg.bits == 8 else np.uint16)


@functools.cache
def _gaussian_kernel(sigma: float) -> FloatArray:
    """The normalised 1-D Gaussian of ``scipy.ndimage.gaussian_filter1d`` (truncated at 4 sigma)."""
    radius = int(4.0 * sigma + 0.5)
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    return k / k.sum()


def _blur(a: FloatArray, sigma_rows: float, sigma_cols: float, border: int) -> FloatArray:
    """Separable Gaussian blur of a 2-D array: sigma_rows along each row (axis 1), sigma_cols along axis 0.

    Equals scipy's ``gaussian_filter1d`` on both axes (``constant`` = BORDER_CONSTANT, ``reflect`` =
    BORDER_REFLECT) up to rounding, but is several times faster. float32 arrays stay float32.
    """
    f32 = a.dtype == np.float32
    kr, kc = _gaussian_kernel(sigma_rows), _gaussian_kernel(sigma_cols)
    return cv2.sepFilter2D(
        np.ascontiguousarray(a),
        cv2.CV_32F if f32 else cv2.CV_64F,
        kr.astype(np.float32) if f32 else kr,
        kc.astype(np.float32) if f32 else kc,
        borderType=border,
    )


def sonar_pings(
    world: World,
    traj: Trajectory,
    ext: Extrinsic,
    times: FloatArray,
    cfg: SonarSimConfig,
    rng: np.random.Generator,
    first_ping_id: int = 1,
) -> list[SonarPing]:
    """Pings at mission times `times` (s)."""
    geom = SonarGeometry.from_config(cfg)
    pos, rot = sensor_poses(traj, ext, np.asarray(times, dtype=np.float64))
    rpy = traj.pose(times).rpy
    out = []
    for i, t in enumerate(times):
        img = render_ping(world, pos[i], rot[i], float(t), geom, cfg, rng)
        heading = (90.0 - np.degrees(rpy[i, 2])) % 360.0
        att = (float(heading), float(-np.degrees(rpy[i, 1])), float(np.degrees(rpy[i, 0])))
        out.append(
            SonarPing(
                float(t),
                first_ping_id + i,
                img,
                geom.bearings_rad,
                geom.range_resolution,
                cfg.range_m,
                att,
                cfg.gain_percent,
                cfg.frequency_hz,
                cfg.speed_of_sound,
            )
        )
    return out
