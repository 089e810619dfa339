"""World model: vertical prisms (circle or convex-polygon footprint x [z_bottom, z_top]) over a planar seabed.

z is up, the water surface is z = 0 and the seabed the plane z = -depth + gx x + gy y (flat by default).
Shapes that differ across the waterline (tapered hulls, riprap slopes, pilings with growth) are stacks of
prisms. A prism may move back and forth along a
straight lane (moving boats). :func:`cast_rays` intersects many rays with the prisms in closed form, each
ray only with those in its azimuth window and nearer than its best hit (a compiled kernel).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from protocol.errors import ConfigError
from protocol.geometry import FloatArray
from tools.sim.cast_kernel import azimuth_bins, batch_extent, first_hits

_EPS = 1e-12
_AZIMUTH_BINS = 720  # prisms are binned by azimuth window in 0.5 deg bins


@dataclass(frozen=True, slots=True)
class Circle:
    cx: float
    cy: float
    r: float


@dataclass(frozen=True, slots=True)
class Polygon:
    """Convex polygon; vertices (K, 2) in counter-clockwise order (checked)."""

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[0] < 3 or v.shape[1] != 2:
            raise ConfigError(f"polygon needs >= 3 (x, y) vertices, got shape {v.shape}")
        e = np.roll(v, -1, axis=0) - v
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if np.any(cross <= 0):
            raise ConfigError("polygon must be strictly convex and counter-clockwise")

    def array(self) -> FloatArray:
        return np.asarray(self.vertices, dtype=np.float64)


Footprint = Circle | Polygon


@dataclass(frozen=True, slots=True)
class Lane:
    """Back-and-forth motion: offset(t) = direction * length * triangle(phase + speed * t / length)."""

    direction: tuple[float, float]
    length: float
    speed: float
    phase: float = 0.0

    def offset(self, t: float | FloatArray) -> FloatArray:
        return lane_offsets(np.asarray(self.direction), self.length, self.speed, self.phase, np.asarray(t, dtype=np.float64))


def lane_offsets(
    direction: FloatArray, length: float | FloatArray, speed: float | FloatArray, phase: float | FloatArray, t: FloatArray
) -> FloatArray:
    """(..., 2) offsets of lanes at times t (broadcast)."""
    u = np.mod(phase + speed * t / length, 2.0)
    pos = np.where(u < 1.0, u, 2.0 - u) * length
    return np.asarray(direction) * pos[..., None]


@dataclass(frozen=True, slots=True)
class Prism:
    """One structure: footprint x [z_bottom, z_top] with the material seen by the sensors."""

    kind: str
    footprint: Footprint
    z_bottom: float
    z_top: float
    reflectivity: float = 60.0
    sonar_strength: float = 1.0
    steel: bool = False
    lane: Lane | None = None
    bottom: bool = False  # part of the seabed for a DVL (rocks, riprap): its beams lock on it

    def __post_init__(self) -> None:
        if not self.z_top > self.z_bottom:
            raise ConfigError(f"{self.kind}: z_top {self.z_top} must exceed z_bottom {self.z_bottom}")
        if isinstance(self.footprint, Circle) and not self.footprint.r > 0:
            raise ConfigError(f"{self.kind}: circle radius must be positive")


@dataclass(frozen=True, slots=True)
class Hits:
    """Per-ray first hit: distance s (inf = none), prism index (-1 = none), unit surface normal (world)."""

    s: FloatArray
    prism: NDArray[np.int64]
    normal: FloatArray


@dataclass(frozen=True)
class World:
    """A named environment: prisms over the seabed z = -depth + seabed_grad . (x, y), and its designed robot routes."""

    name: str
    seed: int
    depth: float
    prisms: tuple[Prism, ...]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    usv_route: tuple[tuple[float, float], ...] = ()
    auv_routes: tuple[tuple[tuple[float, float], ...], ...] = ()
    meta: dict = field(default_factory=dict)
    seabed_grad: tuple[float, float] = (0.0, 0.0)

    def seabed_z(self, xy: FloatArray) -> FloatArray:
        """Seabed height (N,) under points xy (N, 2)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        return -self.depth + xy[:, 0] * self.seabed_grad[0] + xy[:, 1] * self.seabed_grad[1]

    @cached_property
    def arrays(self) -> PrismArrays:
        return PrismArrays.build(self.prisms)

    def kinds(self) -> list[str]:
        return sorted({p.kind for p in self.prisms})

    def cast(
        self,
        origins: FloatArray,
        dirs: FloatArray,
        times: FloatArray | float,
        max_s: FloatArray | float,
        *,
        seabed: bool = False,
        surface: bool = False,
        min_s: FloatArray | None = None,
    ) -> Hits:
        """First hit of each ray among the prisms (and, optionally, the seabed plane and the water surface).

        Seabed hits have prism index -2, surface hits -3. Hits closer than min_s (N,) are ignored.
        """
        origins = np.asarray(origins, dtype=np.float64)
        dirs = np.asarray(dirs, dtype=np.float64)
        n = origins.shape[0]
        max_s = np.broadcast_to(np.asarray(max_s, dtype=np.float64), (n,)).copy()
        times = np.broadcast_to(np.asarray(times, dtype=np.float64), (n,))
        gx, gy = self.seabed_grad
        planes: list[tuple[float, float, float, int]] = []  # z at the origin, gradient, id
        if seabed:
            planes.append((-self.depth, gx, gy, -2))
        if surface:
            planes.append((0.0, 0.0, 0.0, -3))
        plane_s = np.full(n, np.inf)
        plane_id = np.full(n, -1, dtype=np.int64)
        plane_n = np.zeros((n, 3))
        for z, px, py, pid in planes:
            s = plane_distance(origins, dirs, z, (px, py))
            better = s < plane_s
            plane_s[better], plane_id[better] = s[better], pid
            nrm = np.array([-px, -py, 1.0]) / np.sqrt(1.0 + px * px + py * py)
            plane_n[better] = -np.sign(dirs[better] @ nrm)[:, None] * nrm
        max_s = np.minimum(max_s, plane_s)
        hits = cast_rays(self.arrays, origins, dirs, times, max_s, min_s)
        use_plane = (hits.prism < 0) & np.isfinite(plane_s)
        s = np.where(use_plane, plane_s, hits.s)
        prism = np.where(use_plane, plane_id, hits.prism)
        normal = hits.normal.copy()
        normal[use_plane] = plane_n[use_plane]
        return Hits(s, prism, normal)

    def footprints_at(self, t: float) -> list[Footprint]:
        """Footprints at time t (moving prisms translated)."""
        out: list[Footprint] = []
        for p in self.prisms:
            if p.lane is None:
                out.append(p.footprint)
                continue
            dx, dy = p.lane.offset(t)
            f = p.footprint
            out.append(
                Circle(f.cx + dx, f.cy + dy, f.r)
                if isinstance(f, Circle)
                else Polygon(tuple((x + dx, y + dy) for x, y in f.vertices))
            )
        return out

    def horizontal_distance(
        self,
        xy: FloatArray,
        z_range: tuple[float, float],
        t: float = 0.0,
        kinds: set[str] | None = None,
        steel_only: bool = False,
        static_only: bool = False,
        exclude_bottom: bool = False,
    ) -> FloatArray:
        """Distance (N,) from points xy (N, 2) to the nearest footprint of prisms overlapping z_range (0 inside)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        best = np.full(xy.shape[0], np.inf)
        for p, f in zip(self.prisms, self.footprints_at(t), strict=True):
            if p.z_top < z_range[0] or p.z_bottom > z_range[1]:
                continue
            if (kinds is not None and p.kind not in kinds) or (steel_only and not p.steel) or (static_only and p.lane):
                continue
            if exclude_bottom and p.bottom:
                continue
            best = np.minimum(best, footprint_distance(f, xy))
        return best


def footprint_distance(f: Footprint, xy: FloatArray) -> FloatArray:
    """Horizontal distance (N,) from points to a footprint; 0 inside."""
    if isinstance(f, Circle):
        return np.maximum(np.hypot(xy[:, 0] - f.cx, xy[:, 1] - f.cy) - f.r, 0.0)
    v = f.array()
    a, b = v, np.roll(v, -1, axis=0)
    ab = b - a
    ap = xy[:, None, :] - a[None]
    tt = np.clip(np.einsum("nkj,kj->nk", ap, ab) / np.einsum("kj,kj->k", ab, ab), 0.0, 1.0)
    d = np.linalg.norm(ap - tt[..., None] * ab[None], axis=2).min(axis=1)
    cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
    return np.where(np.all(cross >= 0, axis=1), 0.0, d)


def plane_distance(origins: FloatArray, dirs: FloatArray, z: float, grad: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Distance along each ray to the plane z + grad . (x, y) (inf when parallel or behind)."""
    gx, gy = grad
    with np.errstate(divide="ignore", invalid="ignore"):
        if gx == 0.0 and gy == 0.0:
            s = (z - origins[:, 2]) / dirs[:, 2]
        else:
            s = (z + gx * origins[:, 0] + gy * origins[:, 1] - origins[:, 2]) / (dirs[:, 2] - gx * dirs[:, 0] - gy * dirs[:, 1])
    return np.where(np.isfinite(s) & (s > 0), s, np.inf)


@dataclass(frozen=True)
class PrismArrays:
    """Structure-of-arrays form of the prisms, polygons padded to K edges with inert zero edges."""

    is_circle: NDArray[np.bool_]
    center: FloatArray  # (M, 2) circle centre / polygon centroid
    radius: FloatArray  # (M,) circle radius / polygon bounding radius about the centroid
    verts: FloatArray  # (M, K, 2) padded by repeating the last vertex
    edge_n: FloatArray  # (M, K, 2) outward unit normals (0 for padding)
    edge_d: FloatArray  # (M, K) n.p <= d inside (0 for padding)
    n_edges: NDArray[np.int64]  # (M,) real edges of a polygon (0 for a circle)
    zb: FloatArray
    zt: FloatArray
    lane_dir: FloatArray  # (M, 2)
    lane_len: FloatArray
    lane_speed: FloatArray  # 0 = static
    lane_phase: FloatArray

    @classmethod
    def build(cls, prisms: tuple[Prism, ...]) -> PrismArrays:
        m = len(prisms)
        k = max([len(p.footprint.vertices) for p in prisms if isinstance(p.footprint, Polygon)], default=3)
        is_circle = np.zeros(m, dtype=bool)
        center, radius = np.zeros((m, 2)), np.zeros(m)
        verts, edge_n, edge_d = np.zeros((m, k, 2)), np.zeros((m, k, 2)), np.zeros((m, k))
        n_edges = np.zeros(m, dtype=np.int64)
        lane_dir, lane_len, lane_speed, lane_phase = np.zeros((m, 2)), np.ones(m), np.zeros(m), np.zeros(m)
        for i, p in enumerate(prisms):
            f = p.footprint
            if isinstance(f, Circle):
                is_circle[i], center[i], radius[i] = True, (f.cx, f.cy), f.r
                verts[i] = (f.cx, f.cy)
            else:
                v = f.array()
                nv = len(v)
                c = v.mean(axis=0)
                center[i], radius[i] = c, np.linalg.norm(v - c, axis=1).max()
                verts[i, :nv], verts[i, nv:] = v, v[-1]
                n_edges[i] = nv
                e = np.roll(v, -1, axis=0) - v
                n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
                edge_n[i, :nv], edge_d[i, :nv] = n, np.einsum("kj,kj->k", n, v)
            if p.lane is not None:
                lane_dir[i], lane_len[i] = p.lane.direction, p.lane.length
                lane_speed[i], lane_phase[i] = p.lane.speed, p.lane.phase
        zb = np.array([p.z_bottom for p in prisms])
        zt = np.array([p.z_top for p in prisms])
        return cls(is_circle, center, radius, verts, edge_n, edge_d, n_edges, zb, zt, lane_dir, lane_len, lane_speed, lane_phase)

    def offsets(self, idx: NDArray[np.int64], t: FloatArray) -> FloatArray:
        """(P, 2) footprint offsets of prisms idx at times t (zero for static prisms)."""
        return lane_offsets(self.lane_dir[idx], self.lane_len[idx], self.lane_speed[idx], self.lane_phase[idx], t)


def _azimuth_windows(
    arr: PrismArrays, ref: FloatArray, t_ref: float, margin: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per prism: centre azimuth, half-width (pi = all) seen from ref, and a horizontal distance lower bound."""
    off = arr.offsets(np.arange(len(arr.zb)), np.full(len(arr.zb), t_ref))
    verts = arr.verts + off[:, None, :] - ref  # ref at the origin
    cen = arr.center + off - ref
    dc = np.hypot(cen[:, 0], cen[:, 1])
    # exact distance from ref to each polygon (0 inside), circle distance otherwise
    a, ab = verts, np.roll(verts, -1, axis=1) - verts
    den = np.maximum(np.einsum("mkj,mkj->mk", ab, ab), _EPS)
    tt = np.clip(-np.einsum("mkj,mkj->mk", a, ab) / den, 0.0, 1.0)
    edge_dist = np.linalg.norm(a + tt[..., None] * ab, axis=2).min(axis=1)
    inside = np.all(arr.edge_d + np.einsum("mkj,mj->mk", arr.edge_n, off) >= np.einsum("mkj,j->mk", arr.edge_n, ref), axis=1)
    d_poly = np.where(inside, 0.0, edge_dist)
    d_true = np.where(arr.is_circle, np.maximum(dc - arr.radius, 0.0), d_poly)
    dmin = np.maximum(d_true - margin, 0.0)
    c_ang = np.arctan2(cen[:, 1], cen[:, 0])
    va = np.arctan2(verts[..., 1], verts[..., 0]) - c_ang[:, None]
    poly_half = np.abs((va + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        circ_half = np.arcsin(np.clip(arr.radius / np.maximum(dc, _EPS), 0.0, 1.0))
        widen = np.arcsin(np.clip(margin / np.maximum(d_true, _EPS), 0.0, 1.0))
    half = np.where(arr.is_circle, circ_half, poly_half) + widen
    full = d_true <= 2.0 * margin
    return c_ang, np.where(full, np.pi, np.minimum(half, np.pi)), dmin


def cast_rays(
    arr: PrismArrays, origins: FloatArray, dirs: FloatArray, times: FloatArray, max_s: FloatArray, min_s: FloatArray | None = None
) -> Hits:
    """First hit (min_s < s <= max_s; min_s defaults to 0) of each ray among the prisms.

    origins (N, 3), unit dirs (N, 3), times (N,) select the position of moving prisms. The prisms are binned
    by the azimuth window they cover from the batch's origins; the compiled kernel walks each ray's bin.
    """
    n = origins.shape[0]
    best = np.full(n, np.inf)
    prism = np.full(n, -1, dtype=np.int64)
    normal = np.zeros((n, 3))
    if n == 0 or len(arr.zb) == 0:
        return Hits(best, prism, normal)
    origins = np.ascontiguousarray(origins, dtype=np.float64)
    times = np.ascontiguousarray(times, dtype=np.float64)
    rx, ry, spread, t_ref, dt = batch_extent(origins, times)
    margin = spread + arr.lane_speed * dt + 1e-6
    c_ang, half, dmin = _azimuth_windows(arr, np.array([rx, ry]), t_ref, margin)
    keep = dmin <= max_s.max()
    starts, items = azimuth_bins(c_ang, half, dmin, keep, _AZIMUTH_BINS)
    first_hits(
        origins,
        np.ascontiguousarray(dirs, dtype=np.float64),
        times,
        np.ascontiguousarray(max_s, dtype=np.float64),
        np.zeros(n) if min_s is None else np.ascontiguousarray(min_s, dtype=np.float64),
        starts,
        items,
        dmin,
        arr.is_circle,
        arr.center,
        arr.radius,
        arr.n_edges,
        arr.edge_n,
        arr.edge_d,
        arr.zb,
        arr.zt,
        arr.lane_dir,
        arr.lane_len,
        arr.lane_speed,
        arr.lane_phase,
        best,
        prism,
        normal,
    )
    return Hits(best, prism, normal)
