"""Field realism: worlds that differ above and below the water, and field-like navigation errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.geometry import Extrinsic
from tools.sim.config import DvlSimConfig, FieldNavConfig, SimConfig
from tools.sim.mission import dvl_scale_error, mission_info
from tools.sim.nav_sensors import dvl_measurements
from tools.sim.world import Circle, World
from tools.sim.worlds import ENVIRONMENTS, build_world


def _horizontal_hits(world: World, z: float, n: int = 4000) -> np.ndarray:
    """First-hit distances (inf = none within 60 m) of horizontal rays at height z, from random points of
    the world in random directions (the same rays for every z)."""
    xmin, ymin, xmax, ymax = world.bounds
    rng = np.random.default_rng(0)
    o = np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n), np.full(n, z)])
    a = rng.uniform(0, 2 * math.pi, n)
    d = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])
    return world.cast(o, d, 0.0, 60.0).s


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_field_worlds_differ_across_the_waterline(env: str) -> None:
    ideal, field = build_world(env, 2, False), build_world(env, 2, True)
    kinds = {p.kind for p in field.prisms}
    assert {"riprap", "sheet_pile", "rock", "debris", "tyre"} <= kinds
    assert field.seabed_grad != (0.0, 0.0) and ideal.seabed_grad == (0.0, 0.0)
    for p in field.prisms:
        if p.kind in ("fender", "ladder", "railing"):
            assert p.z_bottom >= 0.0  # above water only
        if p.kind in ("rock", "debris", "tyre"):
            assert p.bottom and p.z_top < -2.0  # on the seabed, never seen by the LiDAR

    # what a horizontal ray meets just above the water differs from what it meets 1.5 m below more often
    def differ(w: World) -> float:
        above, below = _horizontal_hits(w, 0.5), _horizontal_hits(w, -1.5)
        same = (above == below) | (np.abs(np.where(np.isfinite(above), above, 0) - np.where(np.isfinite(below), below, 0)) < 0.05)
        return float(np.mean(~same))

    assert differ(field) > differ(ideal) + 0.03


def test_field_hulls_taper_pilings_grow_and_docks_float() -> None:
    world = build_world("harbor", 4, True)
    hulls = [p for p in world.prisms if p.kind == "hull"]
    drafts = sorted(
        {
            -min(
                q.z_bottom
                for q in hulls
                if np.allclose(np.mean(q.footprint.vertices, axis=0), np.mean(p.footprint.vertices, axis=0))
            )
            for p in hulls
        }
    )
    assert len(drafts) == 3 and all(1.0 <= d <= 4.0 for d in drafts)
    for p in hulls:  # deeper tiers are narrower
        span = np.ptp(np.array(p.footprint.vertices), axis=0).max()
        if p.z_top <= -0.3:
            top_tier = next(
                q
                for q in hulls
                if q.z_bottom == -0.3
                and np.allclose(np.mean(q.footprint.vertices, axis=0), np.mean(p.footprint.vertices, axis=0))
            )
            assert span < np.ptp(np.array(top_tier.footprint.vertices), axis=0).max()
    pilings = [p for p in world.prisms if p.kind == "piling"]
    for up in (p for p in pilings if p.z_bottom == -0.3):
        assert isinstance(up.footprint, Circle)
        down = next(
            q
            for q in pilings
            if q.z_top == -0.3
            and isinstance(q.footprint, Circle)
            and (q.footprint.cx, q.footprint.cy) == (up.footprint.cx, up.footprint.cy)
        )
        assert down.footprint.r > up.footprint.r  # type: ignore[union-attr]
    docks = [p for p in world.prisms if p.kind == "floating_dock"]
    assert docks and all(p.z_bottom > 0.0 for p in docks)
    assert all(-1.0 < p.z_bottom and p.z_top <= 0.1 for p in world.prisms if p.kind == "pontoon")


def test_dvl_field_errors() -> None:
    world = World("flat", 0, 8.0, (), (-100.0, -100.0, 100.0, 100.0))
    info = mission_info("bridge", 1, 2, SimConfig())
    traj = info.trajectories["auv1"]
    ext = Extrinsic(0.2, 0.0, -0.2, math.pi, 0.0, 0.0)
    t = np.arange(0.0, 120.0, 0.125)
    cfg = DvlSimConfig(dropout_rate_per_s=0.0)
    field = FieldNavConfig(dvl_outlier_prob=0.05, dvl_structure_dropout_prob=0.0)
    base = dvl_measurements(world, traj, ext, t, cfg, np.random.default_rng(0), np.zeros((0, 2)), 0.01, None)
    got = dvl_measurements(world, traj, ext, t, cfg, np.random.default_rng(0), np.zeros((0, 2)), 0.01, field)
    err = np.array([np.linalg.norm(a.vel_xyz - b.vel_xyz) for a, b in zip(base, got, strict=True)])
    assert all(m.valid for m in got) and 0.02 < np.mean(err > 0.1) < 0.09  # outliers, nothing else
    # a steep seabed (30 deg) loses lock in the field, not in the ideal world
    steep = World("steep", 0, 8.0, (), world.bounds, seabed_grad=(0.0, math.tan(math.radians(30.0))))
    ideal = dvl_measurements(steep, traj, ext, t[:40], cfg, np.random.default_rng(0), np.zeros((0, 2)), 0.01, None)
    fld = dvl_measurements(steep, traj, ext, t[:40], cfg, np.random.default_rng(0), np.zeros((0, 2)), 0.01, field)
    assert sum(m.valid for m in ideal) > 30 and not any(m.valid for m in fld)
    scales = [dvl_scale_error(s, i, SimConfig()) for s in range(20) for i in (1, 2)]
    assert all(0.005 <= abs(x) <= 0.015 for x in scales) and min(scales) < 0 < max(scales)
    assert dvl_scale_error(0, 1, SimConfig(realism="ideal")) == DvlSimConfig().scale_error
