"""The culled, tiered ray caster (tools.sim.world.cast_rays) against a brute-force reference over every prism."""

from __future__ import annotations

import numpy as np
import pytest

from tools.sim.world import PrismArrays, cast_rays, lane_offsets
from tools.sim.worlds import ENVIRONMENTS, build_world


def brute_force(
    arr: PrismArrays, o: np.ndarray, u: np.ndarray, t: np.ndarray, max_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """First hit distance and prism of each ray, testing every ray against every prism (no culling)."""
    best, who = np.full(len(o), np.inf), np.full(len(o), -1)
    for m in range(len(arr.zb)):
        off = lane_offsets(arr.lane_dir[m], arr.lane_len[m], arr.lane_speed[m], arr.lane_phase[m], t)
        px, py = o[:, 0] - off[:, 0], o[:, 1] - off[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            z0, z1 = (arr.zb[m] - o[:, 2]) / u[:, 2], (arr.zt[m] - o[:, 2]) / u[:, 2]
        inside = (o[:, 2] >= arr.zb[m]) & (o[:, 2] <= arr.zt[m])
        flat = u[:, 2] == 0
        lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(z0, z1))
        hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(z0, z1))
        if arr.is_circle[m]:  # |p + s u_h - c| = r
            dx, dy = px - arr.center[m, 0], py - arr.center[m, 1]
            a = u[:, 0] ** 2 + u[:, 1] ** 2
            b = dx * u[:, 0] + dy * u[:, 1]
            disc = b * b - a * (dx * dx + dy * dy - arr.radius[m] ** 2)
            with np.errstate(invalid="ignore", divide="ignore"):
                h_lo = np.where(disc >= 0, (-b - np.sqrt(disc)) / a, np.inf)
                h_hi = np.where(disc >= 0, (-b + np.sqrt(disc)) / a, -np.inf)
        else:  # Cyrus-Beck clipping against the real (unpadded) edges
            h_lo, h_hi = np.full(len(o), -np.inf), np.full(len(o), np.inf)
            for k in np.flatnonzero(np.any(arr.edge_n[m] != 0, axis=1)):
                n, d = arr.edge_n[m, k], arr.edge_d[m, k]
                num, den = d - (n[0] * px + n[1] * py), n[0] * u[:, 0] + n[1] * u[:, 1]
                with np.errstate(divide="ignore", invalid="ignore"):
                    r = num / den
                h_lo = np.where(den < 0, np.maximum(h_lo, r), h_lo)
                h_hi = np.where(den > 0, np.minimum(h_hi, r), h_hi)
                h_lo = np.where((den == 0) & (num < 0), np.inf, h_lo)
        s_in = np.maximum(lo, h_lo)
        ok = (s_in <= np.minimum(np.minimum(hi, h_hi), max_s)) & (s_in > 0) & (s_in < best)
        best, who = np.where(ok, s_in, best), np.where(ok, m, who)
    return best, who


def _rays(world, rng: np.random.Generator, n: int, lidar: bool) -> tuple[np.ndarray, ...]:
    """Rays from points along the world's routes: a LiDAR-like fan above water or sonar-like rays below."""
    route = np.asarray(world.usv_route if lidar else world.auv_routes[0], dtype=np.float64)
    k = rng.integers(0, len(route), n)
    w = rng.random(n)[:, None]
    xy = route[k] * (1 - w) + route[(k + 1) % len(route)] * w + rng.normal(0, 0.3, (n, 2))
    z = rng.uniform(1.6, 2.0, n) if lidar else rng.uniform(-3.0, -1.0, n)
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.radians(rng.uniform(-25, 15, n) if lidar else rng.uniform(-15, 5, n))
    u = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    # one batch of rays spans about one revolution of a moving sensor (spread origins, times)
    o = np.column_stack([xy[:1].repeat(n, 0) + rng.normal(0, 0.05, (n, 2)), z]) if lidar else np.column_stack([xy, z])
    t = rng.uniform(10.0, 10.1, n)
    max_s = np.where(u[:, 2] < 0, np.minimum(100.0, -o[:, 2] / np.minimum(u[:, 2], -1e-12)), 100.0) if lidar else np.full(n, 30.0)
    return o, u, t, max_s


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize("lidar", [True, False])
def test_cast_rays_matches_brute_force(env: str, lidar: bool) -> None:
    world = build_world(env, 5, False)
    rng = np.random.default_rng([5, lidar])
    o, u, t, max_s = _rays(world, rng, 20_000, lidar)
    hits = cast_rays(world.arrays, o, u, t, max_s)
    s_ref, p_ref = brute_force(world.arrays, o, u, t, max_s)
    assert (p_ref >= 0).sum() > 500  # the rays do meet structures
    np.testing.assert_array_equal(hits.prism >= 0, p_ref >= 0)
    got = p_ref >= 0
    np.testing.assert_allclose(hits.s[got], s_ref[got], rtol=0, atol=1e-9)
    same = hits.prism[got] == p_ref[got]
    # a different prism only where two prisms are hit at the same distance (a shared face)
    assert same.mean() > 0.999
    assert np.all(np.isfinite(hits.normal[got])) and np.allclose(np.linalg.norm(hits.normal[got], axis=1), 1.0)
