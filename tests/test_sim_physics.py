"""Simulator physics: LiDAR on a known piling, water mirrors, sonar peak, DVL lock, IMU frames, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from protocol.geometry import Extrinsic, rotation_rpy
from tests.helpers.sim_beams import VLP32C_TABLE_MODEL, directions
from tools.sim.config import DepthSimConfig, DvlSimConfig, FieldNavConfig, ImuSimConfig, LidarSimConfig, SimConfig, SonarSimConfig
from tools.sim.lidar import lidar_packets, sensor_poses
from tools.sim.mission import mission_info, simulate
from tools.sim.nav_sensors import GRAVITY, depth_measurements, dvl_measurements, enu_flu_to_ned_frd, imu_measurements
from tools.sim.sonar import SonarGeometry, render_ping
from tools.sim.trajectory import LoopPath, Trajectory, Wave
from tools.sim.world import Circle, Polygon, Prism, World
from tools.sim.worlds import build_world

ZERO = Wave((0.0,), (0.0,), (0.0,))


def _straight(x0: float, y0: float, z: float, speed: float, heading: float = 0.0) -> Trajectory:
    """A robot at (x0, y0, z) heading `heading` (on a huge loop), moving at `speed`."""
    c, s = math.cos(heading), math.sin(heading)
    corners = ((x0, y0), (x0 + 1e4 * c, y0 + 1e4 * s), (x0 + 1e4 * c - 1e4 * s, y0 + 1e4 * s + 1e4 * c))
    path = LoopPath.from_corners(corners, 1.0)
    s0 = float(path.cum[1]) + 1.0  # the first arc is at the first corner; start on the first straight
    start, _ = path.at(np.array([s0]))
    shift = np.array([x0, y0]) - start[0]
    path = dataclasses.replace(path, start=path.start + shift)
    return Trajectory("r", path, speed, s0, ZERO, z, ZERO, ZERO, ZERO, ZERO, pitch_from_climb=False)


def _piling_world(x: float = 10.0, y: float = 0.0, r: float = 0.3, depth: float = 8.0) -> World:
    return World("one", 0, depth, (Prism("piling", Circle(x, y, r), -depth, 2.0, reflectivity=60.0),), (-50.0, -50.0, 50.0, 50.0))


def _revolution_points(world: World, cfg: LidarSimConfig) -> np.ndarray:
    traj = _straight(0.0, 0.0, 0.0, 0.0)
    ext = Extrinsic(0.0, 0.0, 1.8)
    rng = np.random.default_rng(0)
    pts = []
    for pkt in lidar_packets(world, traj, ext, VLP32C_TABLE_MODEL, 0.0, 0.1, cfg, rng):
        d = directions(pkt.azimuths_deg, 3600.0)
        p = d * pkt.distances_m[..., None]
        pts.append(p[pkt.distances_m > 0])
    return np.concatenate(pts) + np.array([0.0, 0.0, 1.8])


def test_lidar_revolution_of_a_piling_lies_on_its_surface() -> None:
    pts = _revolution_points(_piling_world(), LidarSimConfig(water_reflection_prob=0.0))
    assert len(pts) > 50
    radial = np.hypot(pts[:, 0] - 10.0, pts[:, 1])
    assert np.all(np.abs(radial - 0.3) < 0.1)
    assert np.all(pts[:, 0] < 10.0)  # only the near side is seen
    assert pts[:, 2].min() > -0.05 and pts[:, 2].max() < 2.05  # nothing below the waterline without mirrors


def test_water_reflections_mirror_structure_below_waterline() -> None:
    pts = _revolution_points(_piling_world(), LidarSimConfig(water_reflection_prob=1.0))
    below = pts[pts[:, 2] < -0.05]
    assert len(below) > 20
    radial = np.hypot(below[:, 0] - 10.0, below[:, 1])
    assert np.all(np.abs(radial - 0.3) < 0.1)
    assert below[:, 2].min() > -2.1  # the mirror of the part above water (0 .. 2 m)


def test_lidar_reflectivity_and_no_return() -> None:
    world = _piling_world()
    traj = _straight(0.0, 0.0, 0.0, 0.0)
    pkts = list(
        lidar_packets(
            world,
            traj,
            Extrinsic(0.0, 0.0, 1.8),
            VLP32C_TABLE_MODEL,
            0.0,
            0.1,
            LidarSimConfig(water_reflection_prob=0.0),
            np.random.default_rng(1),
        )
    )
    assert 148 <= len(pkts) <= 152
    dist = np.stack([p.distances_m for p in pkts])
    refl = np.stack([p.reflectivity for p in pkts])
    assert refl.dtype == np.uint8 and np.all(refl[dist == 0] == 0) and refl[dist > 0].min() >= 1
    assert (dist == 0).mean() > 0.95  # water and sky give no return
    az = np.concatenate([p.azimuths_deg for p in pkts])
    assert np.all((az >= 0) & (az < 360)) and np.ptp(az) > 350


def test_sonar_peak_at_piling_range_and_bearing() -> None:
    world = _piling_world(12.0, 3.0, 0.3, depth=8.0)
    cfg = SonarSimConfig(noise_level=1.0)
    geom = SonarGeometry.from_config(cfg)
    origin = np.array([0.0, 0.0, -2.0])
    rot = rotation_rpy(0.0, math.radians(10.0), 0.0)
    img = render_ping(world, origin, rot, 0.0, geom, cfg, np.random.default_rng(0)).astype(float)
    assert img.shape == (750, 512)
    near = img[: int(16.0 / geom.range_resolution)]  # before the seabed appears
    r, b = np.unravel_index(np.argmax(near), near.shape)
    expected_bearing = -math.atan2(3.0, 12.0)  # to port: negative
    assert abs(geom.bearings_rad[b] - expected_bearing) < math.radians(1.5)
    rng_m = r * geom.range_resolution
    assert math.hypot(12.0, 3.0) - 0.5 <= rng_m <= math.hypot(12.0, 3.0) / math.cos(math.radians(20.0)) + 0.2
    # the seabed appears farther out, and the piling casts a shadow on it
    sea = img[int(22 / geom.range_resolution) :]
    noise = img[: int(10.0 / geom.range_resolution)]
    assert sea.mean() > 3 * noise.mean()
    assert sea[:, b - 1 : b + 2].mean() < 0.5 * sea[:, b + 20 : b + 40].mean()


def test_sonar_ping_without_any_echo_is_noise_not_an_error() -> None:
    """A sonar looking up at the surface sees nothing (found by a 1-hour mission: no echo made an int image)."""
    cfg = SonarSimConfig(noise_level=1.0)
    geom = SonarGeometry.from_config(cfg)
    rot = rotation_rpy(0.0, math.radians(-80.0), 0.0)  # nose up
    img = render_ping(_piling_world(-20.0, 0.0), np.array([0.0, 0.0, -1.0]), rot, 0.0, geom, cfg, np.random.default_rng(0))
    assert img.shape == (750, 512) and img.dtype == np.uint8
    assert 0 < img.mean() < 10  # receiver noise only


def test_sonar_bearings_nonuniform_within_fan() -> None:
    geom = SonarGeometry.from_config(SonarSimConfig())
    step = np.diff(geom.bearings_rad)
    assert np.all(step > 0) and step[0] > 1.5 * step[len(step) // 2]
    assert geom.bearings_rad[-1] == pytest.approx(math.radians(65.0))
    assert 500 <= geom.n_ranges <= 1000


def test_dvl_lock_and_velocity() -> None:
    world = _piling_world(500.0, 0.0)
    ext = Extrinsic(0.2, 0.0, -0.2, math.pi, 0.0, 0.0)
    traj = _straight(0.0, 0.0, -2.0, 0.5)
    t = np.arange(0.0, 60.0, 0.125)
    cfg = DvlSimConfig()
    rng = np.random.default_rng(0)
    dropouts = np.array([[10.0, 15.0]])
    ms = dvl_measurements(world, traj, ext, t, cfg, rng, dropouts, cfg.scale_error, None)
    valid = np.array([m.valid for m in ms])
    in_dropout = (t >= 10.0) & (t < 15.0)
    assert not valid[in_dropout].any() and valid[~in_dropout].all()
    vel = np.array([m.vel_xyz for m in ms])
    # DVL frame rolled by pi: forward stays +x, left becomes -y, up becomes -z
    good = vel[valid]
    assert good[:, 0].mean() == pytest.approx(0.5 * (1 + cfg.scale_error), abs=0.003)
    assert np.abs(good[:, 1:].mean(axis=0)).max() < 0.003 and good[:, 0].std() == pytest.approx(0.01, rel=0.3)
    assert np.all(vel[~valid] == -32.768)
    dist = np.array([m.dist_beam for m in ms])
    assert np.allclose(dist[valid], 5.8 / math.cos(math.radians(25.0)), atol=0.05)
    # out of range altitude and a structure under the vehicle both lose lock
    shallow = dvl_measurements(
        world, traj, ext, t[:20], cfg.model_copy(update={"max_altitude_m": 5.0}), rng, dropouts, cfg.scale_error, None
    )
    assert not any(m.valid for m in shallow)
    slab = World(
        "slab",
        0,
        8.0,
        (Prism("wreck", Polygon(((-1.0, -3.0), (30.0, -3.0), (30.0, 3.0), (-1.0, 3.0))), -8.0, -5.0),),
        world.bounds,
    )
    assert not any(m.valid for m in dvl_measurements(slab, traj, ext, t[:20], cfg, rng, np.zeros((0, 2)), cfg.scale_error, None))


def test_vectornav_frames_from_rotation_matrices() -> None:
    rng = np.random.default_rng(3)
    rpy = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.5, 0.5, 50), rng.uniform(-3, 3, 50)])
    ypr = enu_flu_to_ned_frd(rpy)
    enu_to_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
    flu_to_frd = np.diag([1.0, -1.0, -1.0])
    for (r, p, y), (yn, pn, rn) in zip(rpy, ypr, strict=True):
        assert np.allclose(rotation_rpy(rn, pn, yn), enu_to_ned @ rotation_rpy(r, p, y) @ flu_to_frd)
        assert math.remainder(yn - (math.pi / 2 - y), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert pn == pytest.approx(-p) and rn == pytest.approx(r)


def test_imu_bias_and_magnetic_disturbance_near_hulls() -> None:
    world = build_world("harbor", 0, False)
    hull = next(p for p in world.prisms if p.kind == "hull")
    xs = np.array(hull.footprint.vertices)[:, 0]
    cfg = ImuSimConfig(
        yaw_bias_deg=0.0, yaw_bias_walk_deg_per_sqrt_s=0.0, yaw_noise_deg=0.0, attitude_noise_deg=0.0, rate_noise_rps=0.0
    )
    t = np.arange(0.0, 2.0, 0.025)
    near = _straight(float(xs.max()) + 1.0, float(np.mean(np.array(hull.footprint.vertices)[:, 1])), -1.0, 0.5, 1.0)
    far = _straight(0.0, -55.0, -1.0, 0.5, 1.0)
    err = []
    for traj in (near, far):
        m = imu_measurements(world, traj, Extrinsic(), t, cfg, np.random.default_rng(0), None)
        yaw = np.array([x.ypr_deg[0] for x in m])
        err.append(np.abs(np.remainder(yaw - (90.0 - math.degrees(1.0)) + 180, 360) - 180).max())
    assert err[0] > 1.0 and err[1] < 0.1
    biased = imu_measurements(world, far, Extrinsic(), t, ImuSimConfig(), np.random.default_rng(0), None)
    yaw = np.array([x.ypr_deg[0] for x in biased])
    assert 0.5 < abs(np.mean(yaw) - (90.0 - math.degrees(1.0))) < 3.0
    rates = np.array([x.angular_rate_frd for x in biased])
    assert np.abs(rates).max() < 0.05


def test_a_field_gyro_carries_a_constant_bias_on_every_axis() -> None:
    world = build_world("harbor", 0, True)
    cfg = ImuSimConfig(rate_noise_rps=0.0)
    t = np.arange(0.0, 2.0, 0.025)
    far = _straight(0.0, -55.0, -1.0, 0.5, 1.0)  # no rotation: the rates are the bias alone
    ideal = imu_measurements(world, far, Extrinsic(), t, cfg, np.random.default_rng(0), None)
    assert np.abs([x.angular_rate_frd for x in ideal]).max() < 1e-12
    bias = 2e-4
    field = imu_measurements(world, far, Extrinsic(), t, cfg, np.random.default_rng(0), FieldNavConfig(gyro_bias_radps=bias))
    rates = np.array([x.angular_rate_frd for x in field])
    np.testing.assert_allclose(np.abs(rates), bias, rtol=1e-9)
    assert np.ptp(rates, axis=0).max() < 1e-12  # constant over the run


def test_depth_pressure() -> None:
    traj = _straight(0.0, 0.0, -2.5, 0.5)
    ext = Extrinsic(-0.4, 0.0, 0.1)
    cfg = DepthSimConfig()
    m = depth_measurements(traj, ext, np.arange(0.0, 10.0, 0.1), cfg, np.random.default_rng(0))
    depth = (np.array([x.press_abs_hpa for x in m]) - cfg.surface_pressure_hpa) * 100 / (cfg.water_density * GRAVITY)
    assert depth.mean() == pytest.approx(2.4, abs=0.005) and depth.std() == pytest.approx(0.01, rel=0.3)
    pos, _ = sensor_poses(traj, ext, np.array([0.0]))
    assert pos[0, 2] == pytest.approx(-2.4)


def _digest(events: list) -> list:
    out = []
    for e in events:
        arrays = [np.asarray(v) for v in dataclasses.astuple(e.data) if isinstance(v, np.ndarray)]
        out.append((e.t, e.robot, e.sensor, tuple(float(a.astype(float).sum()) for a in arrays)))
    return out


def test_mission_deterministic_ordered_and_complete() -> None:
    cfg = SimConfig(realism="ideal", sonar=SonarSimConfig(n_beams=256, elevation_samples=16))
    a = list(simulate("waterfront", 5, 0.6, 1, cfg, beams=VLP32C_TABLE_MODEL))
    b = list(simulate("waterfront", 5, 0.6, 1, cfg, beams=VLP32C_TABLE_MODEL))
    c = list(simulate("waterfront", 6, 0.6, 1, cfg, beams=VLP32C_TABLE_MODEL))
    assert _digest(a) == _digest(b) and _digest(a) != _digest(c)
    t = [e.t for e in a]
    assert t == sorted(t)
    kinds = {(e.robot, e.sensor) for e in a}
    assert kinds == {
        ("usv", "velodyne"),
        ("usv", "imu"),
        ("usv", "ground_truth"),
        ("auv1", "oculus"),
        ("auv1", "dvl"),
        ("auv1", "imu"),
        ("auv1", "depth"),
        ("auv1", "ground_truth"),
    }
    lat = [e.t - e.t_sensor for e in a if e.sensor != "ground_truth"]
    assert 0 < min(lat) and max(lat) < 0.02
    info = mission_info("waterfront", 5, 2)
    assert info.robots == {"usv": "usv", "auv1": "auv", "auv2": "auv"}
    assert set(info.extrinsics) >= {"usv.velodyne", "auv1.oculus", "auv1.dvl", "auv1.imu", "auv1.depth"}
    assert 1.5 <= info.extrinsics["usv.velodyne"].z <= 2.0
