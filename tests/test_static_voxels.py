"""Static-voxel confirmation, and KISS-ICP odometry that a hull moving alongside does not drag."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.velodyne import Scan
from onboard_usv.config import LidarOdometryConfig
from onboard_usv.lidar_odometry import LidarOdometry
from onboard_usv.static_voxels import StaticVoxels


def _box(center: tuple[float, float], length: float, beam: float, rng: np.random.Generator, n: int) -> np.ndarray:
    """n points on the sides of an axis-aligned box 0.3-1.5 m above the water."""
    side = rng.integers(0, 4, n)
    u = rng.uniform(-0.5, 0.5, n)
    x = np.where(side < 2, u * length, np.where(side == 2, -0.5, 0.5) * length)
    y = np.where(side < 2, np.where(side == 0, -0.5, 0.5) * beam, u * beam)
    return np.column_stack([x + center[0], y + center[1], rng.uniform(0.3, 1.5, n)])


def test_a_structure_is_confirmed_after_confirm_s_of_hits() -> None:
    grid = StaticVoxels(voxel_m=1.0, confirm_s=5.0, gap_s=1.0, range_m=60.0)
    pts = _box((10.0, 4.0), 6.0, 2.0, np.random.default_rng(0), 400)
    for k in range(50):  # 10 Hz for 4.9 s
        grid.observe(pts, 0.1 * k)
    assert not grid.confirmed(pts, 4.9).any()
    grid.observe(pts, 5.0)
    assert grid.confirmed(pts, 5.0).all()
    # not hit for longer than the gap: confirmation starts again
    grid.observe(pts, 6.5)
    assert not grid.confirmed(pts, 6.5).any()
    assert not grid.confirmed(pts, 8.0).any()  # stale too


def test_a_hull_passing_by_is_never_confirmed_but_the_pier_beside_it_is() -> None:
    rng = np.random.default_rng(1)
    grid = StaticVoxels(voxel_m=1.0, confirm_s=10.0, gap_s=1.0, range_m=60.0)
    pier = _box((0.0, 12.0), 30.0, 3.0, rng, 1500)
    for k in range(300):  # 30 s; a 9 m hull at 1 m/s, the slowest and longest the default is meant for
        t = 0.1 * k
        hull = _box((-15.0 + 1.0 * t, 0.0), 9.0, 3.0, rng, 600)
        grid.observe(np.vstack([pier, hull]), t)
        assert not grid.confirmed(hull, t).any()
    assert grid.confirmed(pier, 29.9).mean() > 0.99


@pytest.mark.parametrize("margin_m", [0.0, 0.25])
def test_a_wall_on_a_voxel_face_stays_confirmed_while_the_pose_error_moves_it_across(margin_m: float) -> None:
    """A wall at x = 5 m (a voxel face) seen with a pose error of +-3 cm that changes sign every 2 s: each side's
    voxels go unhit for longer than the gap, so without a margin their runs keep starting again."""
    rng = np.random.default_rng(4)
    grid = StaticVoxels(voxel_m=1.0, confirm_s=5.0, gap_s=1.0, range_m=60.0, margin_m=margin_m)
    shares = []
    for k in range(300):  # 30 s at 10 Hz
        t = 0.1 * k
        wall = np.column_stack([np.full(500, 5.0), rng.uniform(-10.0, 10.0, 500), rng.uniform(0.3, 1.5, 500)])
        wall[:, 0] += 0.03 if (k // 20) % 2 else -0.03
        grid.observe(wall, t)
        if t >= 10.0:
            shares.append(grid.confirmed(wall, t).mean())
    if margin_m > 0.0:
        assert min(shares) == 1.0
    else:
        assert min(shares) == 0.0


def test_a_margin_hits_the_neighbours_of_points_near_a_face_only() -> None:
    grid = StaticVoxels(voxel_m=1.0, confirm_s=0.0, gap_s=1.0, range_m=10.0, margin_m=0.25)
    grid.observe(np.array([[0.5, 0.5, 0.5], [3.9, 3.9, 1.5]]), 0.0)
    voxels = np.array([(x, y, z) for x in range(-1, 6) for y in range(-1, 6) for z in range(3)])
    hit = grid.confirmed(voxels + 0.5, 0.0)  # the voxels' centres
    assert {tuple(v) for v in voxels[hit]} == {(0, 0, 0), (3, 3, 1), (3, 4, 1), (4, 3, 1), (4, 4, 1)}


def test_far_voxels_do_not_alias_into_near_ones() -> None:
    grid = StaticVoxels(voxel_m=1.0, confirm_s=1.0, gap_s=5.0, range_m=10.0)
    near = np.array([[0.5, 0.5, 1.0]])
    far = near + np.array([[grid.n * 1.0, 0.0, 0.0]])  # the same slot of the toroidal array
    for k in range(20):
        grid.observe(far, 0.1 * k)
    assert grid.confirmed(far, 1.9).all()
    assert not grid.confirmed(near, 1.9).any()
    grid.observe(near, 2.0)  # takes the slot over: its run starts now
    assert not grid.confirmed(near, 2.0).any()
    assert not grid.confirmed(far, 2.0).any()


def test_two_voxels_sharing_a_slot_resolve_as_one_vectorised_update() -> None:
    """Points beyond the range the slots span collide with near ones; the later point's voxel takes the slot,
    each point having seen the state from before the scan (the filter's rule written out in numpy)."""
    grid = StaticVoxels(voxel_m=1.0, confirm_s=0.5, gap_s=1.0, range_m=10.0)
    span = grid.n * grid.voxel_m
    rng = np.random.default_rng(3)
    near = np.column_stack([rng.uniform(-9, 9, (300, 2)), rng.uniform(0, 3, 300)])
    far = near[:150] + [span, -span, 0.0]  # the same slots, other voxels
    key, first, last = np.full(grid._key.shape, -1), np.full(grid._key.shape, np.inf), np.full(grid._key.shape, -np.inf)

    def reference(xyz: np.ndarray, t: float) -> None:
        ij = np.floor(xyz[:, :2] / grid.voxel_m).astype(np.int64)
        k = np.clip(np.floor(xyz[:, 2] / grid.voxel_m).astype(np.int64), 0, grid.layers - 1)
        kv = (ij[:, 0] << 32) ^ (ij[:, 1] & 0xFFFFFFFF)
        slot = ((ij[:, 0] % grid.n) * grid.n + ij[:, 1] % grid.n) * grid.layers + k
        same = (key[slot] == kv) & (t - last[slot] <= grid.gap_s)
        first[slot] = np.where(same, first[slot], t)
        last[slot], key[slot] = t, kv

    for step in range(12):
        t = 0.1 * step
        scan = np.vstack([near, far] if step % 3 else [far, near])
        grid.observe(scan, t)
        reference(scan, t)
        np.testing.assert_array_equal(grid._key, key)
        np.testing.assert_array_equal(grid._first, first)
        np.testing.assert_array_equal(grid._last, last)
    assert grid.confirmed(near, 1.1).any() and not grid.confirmed(near, 1.1).all()


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError):
        StaticVoxels(voxel_m=0.0, confirm_s=1.0, gap_s=1.0, range_m=10.0)
    with pytest.raises(ValueError, match="margin_m"):
        StaticVoxels(voxel_m=1.0, confirm_s=1.0, gap_s=1.0, range_m=10.0, margin_m=0.5)
    with pytest.raises(ValueError, match="static_face_margin_voxels"):
        LidarOdometryConfig(static_face_margin_voxels=0.5)


BUILDINGS = ((-30, 25, 12, 8), (0, 28, 10, 14), (25, 24, 8, 6), (55, 30, 14, 10), (-10, -25, 12, 6), (40, -28, 10, 8))


def _scene_scan(t: float, rng: np.random.Generator) -> Scan:
    """The sensor moves along +x at 1 m/s among buildings on both banks (their walls on voxel faces); from 12 s
    (after the map's first ``static_confirm_s``, when it takes every point) a hull overtakes at 2.5 m/s 6 m to
    starboard, as the simulator's boats do in their lanes."""
    x0 = 1.0 * t
    static = [_box((cx, cy), length, beam, rng, 300) for cx, cy, length, beam in BUILDINGS if abs(cx - x0) < 55]
    hull = _box((-20.0 + 2.5 * t, -6.0), 8.0, 3.0, rng, 1500 if t >= 12.0 else 0)
    world = np.vstack([*static, hull])
    pts = np.zeros((len(world), 6), dtype=np.float32)
    pts[:, :3] = world - np.array([x0, 0.0, 0.0])
    return Scan(pts, int(t * 1e9), 0, 0, 0, 0)


@pytest.mark.parametrize("confirm_s", [0.0, 10.0])
def test_a_passing_hull_stays_out_of_the_static_map(confirm_s: float) -> None:
    rng = np.random.default_rng(2)
    cfg = LidarOdometryConfig(
        max_range_m=60.0,
        voxel_size_m=1.0,
        deskew=False,
        max_num_threads=1,
        static_confirm_s=confirm_s,
    )
    odo = LidarOdometry(cfg)
    first = _scene_scan(0.0, rng)
    assert odo.static_mask(first.points, odo.register(first), first.stamp_ns).all()  # nothing confirmed yet
    steps = 300
    for k in range(1, steps):
        pose = odo.register(_scene_scan(0.1 * k, rng))
    assert abs(pose[0, 3] - 0.1 * (steps - 1)) < 0.3 and abs(pose[1, 3]) < 0.3
    cloud = odo.map_points
    in_lane = np.abs(cloud[:, 1] + 6.0) < 2.5  # the hull's lane, where no structure stands
    if confirm_s == 0.0:
        assert in_lane.sum() > 1000  # plain KISS-ICP keeps the hull's smear
    else:
        assert in_lane.sum() == 0
        assert len(cloud) > 1000  # the buildings are in it
    last = _scene_scan(0.1 * steps, rng)
    mask = odo.static_mask(last.points, odo.register(last), last.stamp_ns)
    if confirm_s == 0.0:
        assert mask.all()
    else:  # the scan's last 1,500 points are the hull's
        assert not mask[-1500:].any() and mask[:-1500].mean() > 0.99
