"""Simulator world side: ray casting against brute force, environments, routes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from protocol.errors import ConfigError
from tools.sim.config import MotionConfig
from tools.sim.trajectory import LoopPath, auv_trajectory, clearance, usv_trajectory
from tools.sim.world import Circle, Lane, Polygon, Prism, World, footprint_distance
from tools.sim.worlds import ENVIRONMENTS, build_world


def _toy_world() -> World:
    prisms = (
        Prism("piling", Circle(5.0, 0.0, 0.3), -8.0, 2.0),
        Prism("seawall", Polygon(((10.0, -20.0), (11.0, -20.0), (11.0, 20.0), (10.0, 20.0))), -8.0, 2.0),
        Prism("deck", Polygon(((-6.0, -6.0), (-2.0, -6.0), (-2.0, -2.0), (-6.0, -2.0))), 1.5, 2.5),
        Prism(
            "boat",
            Polygon(((0.0, 8.0), (6.0, 8.0), (7.0, 9.0), (6.0, 10.0), (0.0, 10.0))),
            -1.0,
            1.0,
            lane=Lane((1.0, 0.0), 20.0, 2.0, 0.3),
        ),
    )
    return World("toy", 0, 8.0, prisms, (-30.0, -30.0, 30.0, 30.0))


def _brute_force(world: World, o: np.ndarray, d: np.ndarray, t: float, max_s: float, step: float) -> float:
    ss = np.arange(0.0, max_s, step)
    pts = o + ss[:, None] * d
    inside = np.zeros(len(ss), dtype=bool)
    for p, f in zip(world.prisms, world.footprints_at(t), strict=True):
        inside |= (pts[:, 2] >= p.z_bottom) & (pts[:, 2] <= p.z_top) & (footprint_distance(f, pts[:, :2]) == 0)
    return float(ss[np.argmax(inside)]) if inside.any() else np.inf


def test_cast_matches_brute_force_sampling() -> None:
    world = _toy_world()
    rng = np.random.default_rng(0)
    n = 3000
    o = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1.4, n)])
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    t = rng.uniform(0, 10, n)
    hits = world.cast(o, d, t, 40.0)
    assert np.isfinite(hits.s).sum() > 200
    step = 0.01
    for i in range(0, n, 15):
        ref = _brute_force(world, o[i], d[i], t[i], 40.0, step)
        if np.isinf(ref):
            assert np.isinf(hits.s[i]) or hits.s[i] > 40.0 - step
        else:
            assert hits.s[i] == pytest.approx(ref, abs=step + 1e-9)


def test_normals_and_planes() -> None:
    world = _toy_world()
    o = np.array([[0.0, 0.0, 0.0], [-4.0, -4.0, 0.0], [0.0, 0.0, -1.0]])
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    hits = world.cast(o, d, 0.0, 50.0, seabed=True)
    assert hits.s[0] == pytest.approx(4.7) and np.allclose(hits.normal[0], [-1, 0, 0])
    assert hits.s[1] == pytest.approx(1.5) and np.allclose(hits.normal[1], [0, 0, -1])  # deck underside
    assert hits.prism[2] == -2 and hits.s[2] == pytest.approx(7.0) and np.allclose(hits.normal[2], [0, 0, 1])


def test_polygon_must_be_convex_ccw() -> None:
    with pytest.raises(ConfigError):
        Polygon(((0.0, 0.0), (0.0, 1.0), (1.0, 1.0), (1.0, 0.0)))  # clockwise
    with pytest.raises(ConfigError):
        Polygon(((0.0, 0.0), (2.0, 0.0), (1.0, 0.2), (1.0, 2.0)))  # not convex
    with pytest.raises(ConfigError):
        build_world("lake", 0, False)


@pytest.mark.parametrize("env", ENVIRONMENTS)
def test_environments_deterministic_and_distinct(env: str) -> None:
    a, b, c = build_world(env, 3, False), build_world(env, 3, False), build_world(env, 4, False)
    assert a.prisms == b.prisms and a.depth == b.depth
    assert a.prisms != c.prisms
    xmin, ymin, xmax, ymax = a.bounds
    assert 150 <= xmax - xmin <= 250 and 6 <= a.depth <= 11 or env == "waterfront" and 5.5 <= a.depth <= 7
    assert {"seawall", "building", "boat"} <= set(a.kinds())
    expected = {
        "bridge": {"pylon", "deck"},
        "waterfront": {"piling", "deck", "footbridge"},
        "harbor": {"pier", "floating_dock", "piling", "hull", "superstructure"},
    }[env]
    assert expected <= set(a.kinds())
    if env == "harbor":
        assert sum(p.kind == "hull" for p in a.prisms) == 3
    # decks: nothing under water but the pilings
    for p in a.prisms:
        if p.kind in ("deck", "footbridge", "building", "superstructure"):
            assert p.z_bottom >= 1.5


def test_loop_path_is_continuous() -> None:
    path = LoopPath.from_corners(((0.0, 0.0), (30.0, 0.0), (30.0, 20.0), (0.0, 20.0)), 5.0)
    s = np.linspace(0, path.length, 20001)
    xy, h = path.at(s)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert np.allclose(step, s[1] - s[0], rtol=1e-3)
    assert np.abs(np.diff(np.unwrap(h))).max() < 1e-3
    assert path.length == pytest.approx(2 * 30 + 2 * 20 - 8 * 5 + 2 * np.pi * 5)


@pytest.mark.parametrize("env", ENVIRONMENTS)
@pytest.mark.parametrize("seed", [0, 7])
def test_routes_avoid_structures_and_share_structures(env: str, seed: int) -> None:
    world = build_world(env, seed, False)
    cfg = MotionConfig()
    rng = np.random.default_rng(seed)
    usv = usv_trajectory(world, rng, cfg)
    assert clearance(world, usv, (-0.5, 2.5)) >= cfg.clearance_m
    t = np.arange(0.0, 1200.0, 1.0)
    usv_xy = usv.pose(t).xyz[:, :2]
    waterline = [i for i, p in enumerate(world.prisms) if p.z_bottom < -0.5 and p.z_top > 0.5 and p.lane is None]
    starts = []
    for k in range(3):
        auv = auv_trajectory(world, k, rng, cfg)
        assert clearance(world, auv, (-3.5, -0.5)) >= cfg.clearance_m
        poses = auv.pose(t)
        assert np.all((poses.xyz[:, 2] <= -0.9) & (poses.xyz[:, 2] >= -3.1))
        starts.append(poses.xyz[0, :2])
        shared = 0
        for i in waterline:
            f = world.prisms[i].footprint
            near_auv = footprint_distance(f, poses.xyz[:, :2]).min() < 15.0
            near_usv = footprint_distance(f, usv_xy).min() < 30.0
            shared += near_auv and near_usv
        assert shared >= 2, f"auv{k + 1} shares {shared} structures with the USV"
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(starts) for b in starts[i + 1 :]]
    assert min(gaps) > 10.0


def test_trajectory_speed_and_rates() -> None:
    world = build_world("bridge", 1, False)
    cfg = MotionConfig()
    usv = usv_trajectory(world, np.random.default_rng(1), cfg)
    auv = auv_trajectory(world, 0, np.random.default_rng(2), cfg)
    t = np.arange(5.0, 300.0, 0.5)
    assert np.linalg.norm(usv.velocity_world(t)[:, :2], axis=1).mean() == pytest.approx(1.0, rel=0.05)
    assert np.linalg.norm(auv.velocity_world(t), axis=1).mean() == pytest.approx(0.5, rel=0.05)
    roll = np.degrees(usv.pose(t).rpy[:, 0])
    assert 1.0 < np.abs(roll).max() < 6.0
    # body rates agree with the rotation's derivative: R^T dR/dt = [w]x
    for traj in (usv, auv):
        dt = 1e-4
        r0, r1 = traj.pose(t).rotation(), traj.pose(t + dt).rotation()
        w_x = np.einsum("nji,njk->nik", r0, r1 - r0) / dt
        w = np.column_stack([w_x[:, 2, 1], w_x[:, 0, 2], w_x[:, 1, 0]])
        assert np.allclose(traj.body_rates(t + dt / 2), w, atol=2e-3)


def test_moving_boat_footprint_follows_lane() -> None:
    world = _toy_world()
    boat = world.prisms[3]
    f0, f5 = world.footprints_at(0.0)[3], world.footprints_at(5.0)[3]
    shift = np.asarray(f5.vertices) - np.asarray(f0.vertices)
    assert np.allclose(shift[:, 1], 0.0) and np.allclose(shift[:, 0], shift[0, 0])
    assert abs(shift[0, 0]) == pytest.approx(10.0) or abs(shift[0, 0]) < 10.0  # bounced within the lane
    assert dataclasses.replace(boat, lane=None).lane is None
