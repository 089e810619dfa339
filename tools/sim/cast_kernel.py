"""Compiled first-hit kernel of the prism ray caster (numba): per ray, the prisms of its azimuth bin.

The caller (:func:`tools.sim.world.cast_rays`) bins the prisms by the azimuth window they cover seen from
the batch of origins, each bin's prisms sorted by their horizontal distance lower bound; a ray walks its
bin's list until that bound exceeds the horizontal length of the best hit so far.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

_EPS = 1e-12


@numba.njit(cache=True)
def batch_extent(origins: NDArray[np.float64], times: NDArray[np.float64]) -> tuple[float, float, float, float, float]:
    """Mean origin (x, y), the largest horizontal distance of an origin from it, mean time and the largest
    time difference from it."""
    n = origins.shape[0]
    rx = ry = tm = 0.0
    for i in range(n):
        rx += origins[i, 0]
        ry += origins[i, 1]
        tm += times[i]
    rx, ry, tm = rx / n, ry / n, tm / n
    spread = dt = 0.0
    for i in range(n):
        spread = max(spread, math.hypot(origins[i, 0] - rx, origins[i, 1] - ry))
        dt = max(dt, abs(times[i] - tm))
    return rx, ry, spread, tm, dt


@numba.njit(cache=True)
def azimuth_bins(
    c_ang: NDArray[np.float64], half: NDArray[np.float64], dmin: NDArray[np.float64], keep: NDArray[np.bool_], n_bins: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """CSR lists (starts (n_bins + 1,), items) of the kept prisms whose window [c - half, c + half] overlaps
    each bin of [-pi, pi), every list sorted by dmin."""
    m = c_ang.size
    width = 2.0 * math.pi / n_bins
    counts = np.zeros(n_bins, np.int64)
    lo_bin = np.zeros(m, np.int64)
    n_cov = np.zeros(m, np.int64)
    for j in range(m):
        if not keep[j]:
            continue
        if half[j] >= math.pi:
            lo_bin[j], n_cov[j] = 0, n_bins
        else:
            lo = c_ang[j] - half[j]
            b0 = int(math.floor((lo + math.pi) / width))
            b1 = int(math.floor((c_ang[j] + half[j] + math.pi) / width))
            lo_bin[j], n_cov[j] = b0, min(b1 - b0 + 1, n_bins)
        for k in range(n_cov[j]):
            counts[(lo_bin[j] + k) % n_bins] += 1
    starts = np.zeros(n_bins + 1, np.int64)
    for b in range(n_bins):
        starts[b + 1] = starts[b] + counts[b]
    items = np.zeros(starts[n_bins], np.int64)
    fill = starts[:-1].copy()
    for j in np.argsort(dmin, kind="mergesort"):
        for k in range(n_cov[j]):
            b = (lo_bin[j] + k) % n_bins
            items[fill[b]] = j
            fill[b] += 1
    return starts, items


@numba.njit(cache=True)
def first_hits(
    origins: NDArray[np.float64],
    dirs: NDArray[np.float64],
    times: NDArray[np.float64],
    max_s: NDArray[np.float64],
    min_s: NDArray[np.float64],
    starts: NDArray[np.int64],
    items: NDArray[np.int64],
    dmin: NDArray[np.float64],
    is_circle: NDArray[np.bool_],
    center: NDArray[np.float64],
    radius: NDArray[np.float64],
    n_edges: NDArray[np.int64],
    edge_n: NDArray[np.float64],
    edge_d: NDArray[np.float64],
    zb: NDArray[np.float64],
    zt: NDArray[np.float64],
    lane_dir: NDArray[np.float64],
    lane_len: NDArray[np.float64],
    lane_speed: NDArray[np.float64],
    lane_phase: NDArray[np.float64],
    best: NDArray[np.float64],
    prism: NDArray[np.int64],
    normal: NDArray[np.float64],
) -> None:
    """Fill best (distance, inf = none), prism (-1 = none) and normal (unit, world) of each ray's first hit
    with min_s < s <= max_s."""
    n_bins = starts.size - 1
    width = 2.0 * math.pi / n_bins
    for i in range(origins.shape[0]):
        if not max_s[i] > 0.0:
            continue
        ux, uy, uz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        horiz = math.sqrt(ux * ux + uy * uy)
        b = int(math.floor((math.atan2(uy, ux) + math.pi) / width))
        b = min(max(b, 0), n_bins - 1)
        s_best = math.inf
        j_best = -1
        nx = ny = nz = 0.0
        for k in range(starts[b], starts[b + 1]):
            j = items[k]
            if dmin[j] > min(s_best, max_s[i]) * horiz:
                break  # sorted by dmin: no later prism can be nearer
            oz = origins[i, 2]
            # vertical slab
            if abs(uz) < _EPS:
                if oz < zb[j] or oz > zt[j]:
                    continue
                zin, zout = -math.inf, max_s[i]
            else:
                z0 = (zb[j] - oz) / uz
                z1 = (zt[j] - oz) / uz
                zin, zout = min(z0, z1), min(max(z0, z1), max_s[i])
            if zout < max(zin, 0.0) or dmin[j] > zout * horiz:
                continue  # out of the prism's heights before it could reach it
            ox, oy = origins[i, 0], origins[i, 1]
            if lane_speed[j] > 0.0:
                u = (lane_phase[j] + lane_speed[j] * times[i] / lane_len[j]) % 2.0
                pos = (u if u < 1.0 else 2.0 - u) * lane_len[j]
                ox -= lane_dir[j, 0] * pos
                oy -= lane_dir[j, 1] * pos
            entering = -1
            if is_circle[j]:
                px, py = ox - center[j, 0], oy - center[j, 1]
                a = ux * ux + uy * uy
                c = px * px + py * py - radius[j] * radius[j]
                if a <= _EPS:
                    if c > 0.0:
                        continue
                    hin, hout = -math.inf, math.inf
                else:
                    bb = px * ux + py * uy
                    disc = bb * bb - a * c
                    if disc < 0.0:
                        continue
                    sq = math.sqrt(disc)
                    hin, hout = (-bb - sq) / a, (-bb + sq) / a
            else:  # Cyrus-Beck: entry = last entering edge, exit = first leaving edge
                hin, hout = -math.inf, math.inf
                miss = False
                for e in range(n_edges[j]):
                    enx, eny = edge_n[j, e, 0], edge_n[j, e, 1]
                    num = edge_d[j, e] - (enx * ox + eny * oy)
                    den = enx * ux + eny * uy
                    if den < -_EPS:
                        r = num / den
                        if r > hin:
                            hin, entering = r, e
                    elif den > _EPS:
                        hout = min(hout, num / den)
                    elif num < -1e-9:
                        miss = True
                        break
                if miss:
                    continue
            s_enter = max(hin, zin)
            if s_enter <= min(hout, zout) and s_enter > min_s[i] and s_enter < s_best:
                s_best, j_best = s_enter, j
                if zin > hin:
                    nx, ny, nz = 0.0, 0.0, -math.copysign(1.0, uz)
                elif is_circle[j]:
                    r_safe = max(radius[j], _EPS)
                    nx = (ox + s_enter * ux - center[j, 0]) / r_safe
                    ny = (oy + s_enter * uy - center[j, 1]) / r_safe
                    nz = 0.0
                else:
                    nx, ny, nz = edge_n[j, entering, 0], edge_n[j, entering, 1], 0.0
        if j_best >= 0:
            best[i] = s_best
            prism[i] = j_best
            normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
