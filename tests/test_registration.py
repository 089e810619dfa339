import math

import numpy as np
import pytest

from benchmarks.bench_registration import make_case, pose_error
from onboard_usv import correlative
from onboard_usv.registration import (
    RotationWindow,
    TargetCache,
    compass_window,
    prepare_target,
    register,
    search_points,
    search_window,
)
from onboard_usv.registration_config import RegistrationConfig
from onboard_usv.submaps import Submap, unit_rows
from protocol.errors import WaterlineError
from protocol.geometry import se2_compose, se2_inverse, transform_points_2d, wrap_angle

CFG = RegistrationConfig(overlap_min=0.55, ambiguity_max=None)  # the lineage gate: these scenes carry 20-30 % outliers on purpose


def _grids(target):
    return correlative.ScoreGrids(target, CFG.cell_m, CFG.score_radius_m, CFG.translation_levels)


@pytest.mark.parametrize(("seed", "outliers", "noise"), [(0, 0.25, 0.07), (3, 0.2, 0.05), (4, 0.3, 0.1), (7, 0.25, 0.1)])
def test_recovers_unknown_offset_without_a_guess(seed, outliers, noise):
    case = make_case(seed, outlier_fraction=outliers, noise=noise)
    assert math.hypot(*case.truth[:2]) <= 40.0
    # the sonar submap sees only part of the LiDAR scene
    assert np.ptp(case.source, axis=0).max() < 0.6 * np.ptp(case.target, axis=0).max()
    result = register(case.source, case.target, CFG)
    dt, dr = pose_error(result, case.truth)
    assert dt <= 0.2 and dr <= 1.0, (dt, dr, result.pose, case.truth)
    assert result.success
    assert result.overlap >= CFG.overlap_min
    assert 0.0 < result.score <= 1.0
    assert result.rmse < 0.3
    assert set(result.timings) == {"prepare_ms", "global_ms", "refine_ms"}
    assert not result.rotation_window and result.nodes > 0


def test_overlap_gate_rejects_a_sonar_submap_of_another_scene():
    case = make_case(0, mismatched=True)
    result = register(case.source, case.target, CFG)
    assert result.overlap < CFG.overlap_min
    assert not result.success


def test_initial_guess_narrows_the_search_and_gives_the_same_answer():
    case = make_case(5)
    free = register(case.source, case.target, CFG)
    guess = se2_compose(case.truth, (1.5, -2.0, math.radians(6.0)))
    guided = register(case.source, case.target, CFG, initial_guess=guess)
    assert guided.success and free.success
    assert math.hypot(guided.pose[0] - free.pose[0], guided.pose[1] - free.pose[1]) < 0.02
    assert abs(guided.pose[2] - free.pose[2]) < math.radians(0.1)
    window = search_window(search_points(case.source, CFG), case.target, CFG, guess)
    assert (window.n_rot - 1) * window.step < 2 * (math.radians(CFG.search_angle_deg) + window.step)
    assert window.centre_hi[0] - window.centre_lo[0] == pytest.approx(2 * CFG.search_radius_m)


def test_branch_and_bound_finds_the_exhaustive_optimum():
    case = make_case(1)
    pts = search_points(case.source, CFG)
    for guess in (None, se2_compose(case.truth, (3.0, 1.0, 0.2))):
        window = search_window(pts, case.target, CFG, guess)
        problem = correlative.build_problem(pts, _grids(case.target), window)
        fast = correlative.branch_and_bound(problem, CFG.batch_size)
        slow = correlative.exhaustive_search(problem)
        assert fast.raw_score == slow.raw_score
        assert fast.nodes < slow.nodes / (100 if guess is None else 2)


@pytest.mark.slow
def test_the_second_peak_of_branch_and_bound_is_the_exhaustive_one():
    """The ambiguity (best separated peak over the optimum) that branch and bound finds from its pruned nodes is the
    one scoring every pose finds, on scenes whose repeated pilings make it high and on ones where it is not."""
    seen = []
    for seed in (1, 5, 11, 12):
        case = make_case(seed)
        pts = search_points(case.source, CFG)
        window = search_window(pts, case.target, CFG, None)
        problem = correlative.build_problem(pts, _grids(case.target), window)
        separation = correlative.Separation(
            math.ceil(CFG.ambiguity_separation_m / CFG.cell_m),
            math.ceil(math.radians(CFG.ambiguity_separation_deg) / window.step),
            0.5,
        )
        fast = correlative.branch_and_bound(problem, CFG.batch_size, separation)
        slow = correlative.exhaustive_search(problem, separation)
        assert fast.raw_score == slow.raw_score and fast.second_score == pytest.approx(slow.second_score)
        seen.append(slow.second_score / slow.score)
    assert max(seen) > 0.9 and min(seen) < max(seen)


def test_every_bound_covers_the_leaves_below_it():
    case = make_case(2)
    pts = search_points(case.source, CFG)
    problem = correlative.build_problem(pts, _grids(case.target), search_window(pts, case.target, CFG, None))
    flat = correlative.flat_offsets(problem)
    rng = np.random.default_rng(0)
    for lvl, (k, m) in enumerate(problem.schedule.tolist()):
        rot = rng.integers(0, problem.n_rot, 30) // 2**m * 2**m
        tx = rng.integers(problem.t_lo[0], problem.t_hi[0] + 1, 30)
        ty = rng.integers(problem.t_lo[1], problem.t_hi[1] + 1, 30)
        bounds = correlative._bounds(problem, flat, np.column_stack((np.full(30, lvl), rot, tx, ty)))
        for b, r0, x0, y0 in zip(bounds, rot, tx, ty):
            r, x, y = (
                a.ravel()
                for a in np.meshgrid(np.arange(r0, r0 + 2**m), np.arange(x0, x0 + 2**k), np.arange(y0, y0 + 2**k), indexing="ij")
            )
            leaves = correlative._bounds(problem, flat, np.column_stack((np.zeros(len(r), np.int64), r, x, y)))
            assert b >= leaves.max()


def test_information_is_symmetric_and_weak_along_a_lone_wall():
    rng = np.random.default_rng(4)
    wall = np.column_stack((np.linspace(-20, 20, 400), np.zeros(400)))
    corner = np.vstack((wall, np.column_stack((np.full(200, 20.0), np.linspace(0, 20, 200)))))
    truth = (3.0, -2.0, 0.4)
    source = transform_points_2d(se2_inverse(truth), corner) + rng.normal(0, 0.03, corner.shape)
    result = register(source, corner, CFG, initial_guess=truth)
    info = result.information
    np.testing.assert_allclose(info, info.T)
    assert np.all(np.linalg.eigvalsh(info) > 0)
    dt, dr = pose_error(result, truth)
    assert dt < 0.05 and dr < 0.2
    # a wall alone: translation along it is unobservable. In the Pose2 tangent frame (the source's axes)
    # the wall's direction (world x) is R(-theta) e_x.
    lone = transform_points_2d(se2_inverse(truth), wall) + rng.normal(0, 0.03, wall.shape)
    info_wall = register(lone, wall, CFG, initial_guess=truth).information
    c, s = math.cos(truth[2]), math.sin(truth[2])
    along, across = np.array([c, -s, 0.0]), np.array([s, c, 0.0])
    assert along @ info_wall @ along < 1e-3 * (across @ info_wall @ across)
    assert along @ info @ along > 0.1 * (across @ info @ across)


def test_degenerate_inputs():
    few = register(np.zeros((3, 2)), np.random.default_rng(0).random((100, 2)), CFG)
    assert not few.success and few.n_points == 0
    with pytest.raises(WaterlineError, match="source points"):
        register(np.full((50, 2), np.nan), np.zeros((50, 2)), CFG)
    with pytest.raises(WaterlineError, match="target points"):
        prepare_target(np.full((50, 2), np.nan), CFG)


def test_a_search_grid_too_large_is_refused():
    rng = np.random.default_rng(0)
    target = rng.uniform(-50_000, 50_000, (100, 2))
    uncropped = CFG.model_copy(update={"target_radius_m": None, "keyframe_distance_m": None})
    with pytest.raises(WaterlineError, match="too large"):
        register(rng.uniform(-10, 10, (100, 2)), target, uncropped)


# ------------------------------------------------------------------ compass window, crop, prepared targets
def test_compass_window_gives_the_answer_with_fewer_nodes():
    case = make_case(6)
    window = RotationWindow(case.truth[2] + math.radians(4.0), math.radians(20.0))
    full = register(case.source, case.target, CFG)
    windowed = register(case.source, case.target, CFG, rotation_window=window)
    assert windowed.rotation_window and not full.rotation_window
    dt, dr = pose_error(windowed, case.truth)
    assert windowed.success and dt <= 0.2 and dr <= 1.0
    assert windowed.nodes < full.nodes
    # every rotation searched lies in the window (to one step)
    pts = search_points(case.source, CFG)
    sw = search_window(pts, case.target, CFG, None, window)
    angles = sw.theta0 + sw.step * np.arange(sw.n_rot)
    assert np.all(np.abs(wrap_angle(angles - window.centre_rad)) <= window.half_width_rad + sw.step)
    assert sw.n_rot < 0.2 * search_window(pts, case.target, CFG, None).n_rot


def test_a_pose_outside_the_compass_window_is_not_returned():
    case = make_case(0)
    window = RotationWindow(case.truth[2] + math.radians(90.0), math.radians(20.0))
    result = register(case.source, case.target, CFG, rotation_window=window)
    assert result.rotation_window and not result.success
    assert pose_error(result, case.truth)[1] > 40.0
    pts = search_points(case.source, CFG)
    problem = correlative.build_problem(pts, _grids(case.target), search_window(pts, case.target, CFG, None, window))
    found = correlative.branch_and_bound(problem, CFG.batch_size)
    assert abs(wrap_angle(found.pose[2] - window.centre_rad)) <= window.half_width_rad + problem.angles[1] - problem.angles[0]


def test_a_window_as_wide_as_the_turn_is_the_full_turn():
    case = make_case(3)
    wide = register(case.source, case.target, CFG, rotation_window=RotationWindow(0.3, math.pi))
    full = register(case.source, case.target, CFG)
    assert not wide.rotation_window
    assert wide.pose == full.pose and wide.nodes == full.nodes


def test_compass_window_from_the_two_headings():
    cfg = CFG.model_copy(update={"heading_window_deg": 15.0})
    w = compass_window(3.0, -3.0, cfg)
    assert w is not None
    assert w.centre_rad == pytest.approx(6.0 - 2 * math.pi) and w.half_width_rad == pytest.approx(math.radians(15.0))
    assert w.contains(w.centre_rad + math.radians(14.0)) and not w.contains(w.centre_rad - math.radians(16.0))
    assert compass_window(3.0, None, cfg) is None
    assert compass_window(3.0, 1.0, cfg.model_copy(update={"heading_window_deg": None})) is None


def test_far_lidar_returns_are_cropped_and_change_nothing():
    case = make_case(4, large=True)
    rng = np.random.default_rng(1)
    r, a = rng.uniform(CFG.target_radius_m + 1.0, 200.0, 20_000), rng.uniform(-math.pi, math.pi, 20_000)
    far = np.vstack((case.target, np.column_stack((r * np.cos(a), r * np.sin(a)))))
    near_only = prepare_target(case.target, CFG)
    with_far = prepare_target(far, CFG)
    assert np.array_equal(near_only.points, with_far.points)
    assert np.all(np.hypot(*with_far.points.T) <= CFG.target_radius_m)
    a_res, b_res = register(case.source, case.target, CFG), register(case.source, far, CFG)
    assert a_res.pose == b_res.pose and a_res.nodes == b_res.nodes
    dt, dr = pose_error(a_res, case.truth)
    assert a_res.success and dt <= 0.2 and dr <= 1.0
    # the whole 200 m target (no crop, no keyframe-distance window) finds the same pose with more work
    whole = CFG.model_copy(update={"target_radius_m": None, "keyframe_distance_m": None})
    w_res = register(case.source, case.target, whole)
    assert pose_error(w_res, a_res.pose)[0] < 0.05 and w_res.nodes > a_res.nodes


def test_translation_window_is_bounded_by_the_keyframe_distance():
    case = make_case(4, large=True)
    pts = search_points(case.source, CFG)
    reach = CFG.keyframe_distance_m + float(np.hypot(*pts.mean(axis=0)))
    sw = search_window(pts, case.target, CFG, None)
    assert max(abs(v) for v in (*sw.centre_lo, *sw.centre_hi)) == pytest.approx(reach)
    box = search_window(pts, case.target, CFG.model_copy(update={"keyframe_distance_m": None}), None)
    assert box.centre_hi[0] - box.centre_lo[0] > 4 * (sw.centre_hi[0] - sw.centre_lo[0])
    # a target wholly out of reach: no search at all
    away = case.target + np.array([500.0, 0.0])
    res = register(case.source, away, CFG.model_copy(update={"target_radius_m": None}))
    assert not res.success and res.nodes == 0


def test_cached_targets_give_identical_results():
    cases = [make_case(s) for s in (1, 2)]
    cache = TargetCache(CFG.model_copy(update={"target_cache_size": 1}))
    for case in cases:
        # several sources against one target: the later ones reuse the filtered grids the earlier ones built
        sources = [case.source, case.source[::2], transform_points_2d((1.0, -2.0, 0.5), case.source)]
        for src in sources:
            for window in (None, RotationWindow(case.truth[2], math.radians(20.0))):
                fresh = register(src, case.target, CFG, rotation_window=window)
                cached = register(src, cache.get(case.name, case.target), CFG, rotation_window=window)
                assert cached.pose == fresh.pose and cached.nodes == fresh.nodes and cached.score == fresh.score
                np.testing.assert_array_equal(cached.information, fresh.information)
                assert (cached.overlap, cached.rmse, cached.success) == (fresh.overlap, fresh.rmse, fresh.success)
                assert "prepare_ms" in fresh.timings and "prepare_ms" not in cached.timings
    assert len(cache) == 1 and cases[1].name in cache and cases[0].name not in cache
    assert (cache.misses, cache.hits) == (2, 2 * 3 * 2 - 2)
    with pytest.raises(WaterlineError, match="another registration config"):
        register(cases[1].source, cache.get(cases[1].name, cases[1].target), CFG.model_copy(update={"cell_m": 0.4}))


def test_target_cache_keeps_the_most_recently_used():
    cache = TargetCache(CFG.model_copy(update={"target_cache_size": 2}))
    pts = make_case(0).target
    cache.get(1, pts)
    cache.get(2, pts)
    cache.get(1, pts)  # 1 is now the most recent
    cache.get(3, pts)  # evicts 2
    assert 1 in cache and 3 in cache and 2 not in cache
    assert (cache.hits, cache.misses) == (1, 3) and cache.nbytes > 0


def test_heading_gate_moved_into_registration_and_the_old_key_is_read():
    from onboard_usv.config import UsvConfig

    assert UsvConfig().registration.heading_window_deg == 20.0
    old = UsvConfig.model_validate({"heading_gate_deg": 12.0, "registration": {"cell_m": 0.4}})
    assert old.registration.heading_window_deg == 12.0 and old.registration.cell_m == 0.4
    assert UsvConfig.model_validate({"heading_gate_deg": None}).registration.heading_window_deg is None
    with pytest.raises(ValueError, match="both given"):
        UsvConfig.model_validate({"heading_gate_deg": 12.0, "registration": {"heading_window_deg": 10.0}})


def _score_maps(problem):
    """Every discrete pose's raw score, (n_rot, nx, ny)."""
    return np.stack([correlative.score_map(problem, rot) for rot in range(problem.n_rot)])


@pytest.mark.parametrize(("seed", "guided", "turn"), [(1, False, True), (2, False, False), (5, True, False), (6, False, True)])
def test_the_second_peak_is_the_best_separated_pose(seed, guided, turn):
    case = make_case(seed)
    pts = search_points(case.source, CFG)
    guess = se2_compose(case.truth, (2.0, -1.0, 0.1)) if guided else None
    window = None if turn else RotationWindow(case.truth[2], math.radians(30.0))
    problem = correlative.build_problem(pts, _grids(case.target), search_window(pts, case.target, CFG, guess, window))
    assert problem.full_turn == turn
    sep = correlative.Separation(3, 4, 0.3)
    found = correlative.branch_and_bound(problem, CFG.batch_size, sep)
    plain = correlative.branch_and_bound(problem, CFG.batch_size)
    assert found.raw_score == plain.raw_score and found.pose == plain.pose
    scores = _score_maps(problem)
    rot, ix, iy = np.unravel_index(int(np.argmax(scores)), scores.shape)
    assert scores[rot, ix, iy] == found.raw_score
    r, x, y = np.meshgrid(*(np.arange(n) for n in scores.shape), indexing="ij")
    dr = np.abs(r - rot)
    if turn:
        dr = np.minimum(dr, problem.n_rot - dr)
    near = (dr <= sep.rotations) & (np.abs(x - ix) <= sep.cells) & (np.abs(y - iy) <= sep.cells)
    second = scores[~near].max()
    expected = second if second >= math.ceil(sep.floor * found.raw_score) else 0
    assert round(found.second_score * problem.max_score) == expected
    assert 0.0 < found.second_score < found.score


def test_a_straight_wall_is_ambiguous_and_ill_conditioned():
    rng = np.random.default_rng(3)
    wall = np.column_stack([rng.uniform(-40.0, 40.0, 3000), rng.normal(0.0, 0.03, 3000)])
    part = wall[np.abs(wall[:, 0] - 5.0) < 12.0][::3]
    source = part + rng.normal(0.0, 0.05, part.shape)
    cfg = CFG.model_copy(update={"heading_window_deg": 20.0})
    result = register(source, wall, cfg, rotation_window=RotationWindow(0.0, math.radians(20.0)))
    assert result.ambiguity > 0.9
    wall_conditioning = result.conditioning
    assert wall_conditioning < 0.1
    corner = np.vstack([wall, np.column_stack([rng.normal(0.0, 0.03, 800), rng.uniform(0.0, 15.0, 800)])])
    near = corner[np.hypot(corner[:, 0] - 2.0, corner[:, 1] - 3.0) < 12.0][::2]
    result = register(near, corner, cfg, rotation_window=RotationWindow(0.0, math.radians(20.0)))
    assert result.success and result.conditioning > 3 * wall_conditioning
    assert result.ambiguity < 0.9


def test_guided_registrations_have_their_own_overlap_gate():
    case = make_case(5)
    guess = se2_compose(case.truth, (1.0, -1.0, math.radians(3.0)))
    free = register(case.source, case.target, CFG)
    strict = CFG.model_copy(update={"overlap_min": min(1.0, free.overlap + 0.05), "guided_overlap_min": None})
    assert not register(case.source, case.target, strict).success
    assert not register(case.source, case.target, strict, initial_guess=guess).success  # None: overlap_min for both
    guided_gate = strict.model_copy(update={"guided_overlap_min": free.overlap - 0.05})
    guided = register(case.source, case.target, guided_gate, initial_guess=guess)
    assert guided.success and guided.overlap == pytest.approx(free.overlap, abs=0.02)
    assert not register(case.source, case.target, guided_gate).success  # the global search keeps overlap_min


def test_the_search_keeps_every_leaf_and_unexpanded_node_that_could_reach_its_share_of_the_best() -> None:
    """What the second-peak search starts from: every pose scoring at least ``keep_ratio`` of the optimum is a kept
    leaf or lies under a kept node never expanded, and nothing kept is bounded below that share."""
    case = make_case(3)
    pts = search_points(case.source, CFG)
    window = search_window(pts, case.target, CFG, None, RotationWindow(case.truth[2], math.radians(20.0)))
    problem = correlative.build_problem(pts, _grids(case.target), window)
    flat = correlative.flat_offsets(problem)
    top = len(problem.schedule) - 1
    tb, rb = (2 ** problem.schedule[top]).tolist()
    grid = np.meshgrid(
        [top],
        np.arange(0, problem.n_rot, rb),
        np.arange(problem.t_lo[0], problem.t_hi[0] + 1, tb),
        np.arange(problem.t_lo[1], problem.t_hi[1] + 1, tb),
        indexing="ij",
    )
    nodes = np.column_stack([g.ravel() for g in grid]).astype(np.int64)
    ratio = 0.6
    best, leaf, scored, kept = correlative._search(
        problem,
        flat,
        correlative._child_steps(problem.schedule),
        nodes,
        correlative._bounds(problem, flat, nodes),
        CFG.batch_size,
        -1,
        None,
        ratio,
    )
    scores = _score_maps(problem)
    assert best == scores.max() and scores[leaf[1], leaf[2] - problem.t_lo[0], leaf[3] - problem.t_lo[1]] == best
    assert len(kept) and kept[:, 0].min() >= ratio * best and scored >= len(kept)
    covered = np.zeros(scores.shape, bool)
    for _, _, lvl, rot, tx, ty in kept.tolist():
        k, m = problem.schedule[lvl].tolist()
        x0, y0 = tx - problem.t_lo[0], ty - problem.t_lo[1]
        covered[rot : rot + 2**m, max(x0, 0) : x0 + 2**k, max(y0, 0) : y0 + 2**k] = True
    assert covered[scores >= ratio * best].all()


def _pylon_by_a_wall(rng, faces, wall_x, origin):
    """A seawall along y = 15 m (x in `wall_x`) and the `faces` ("west", "east") of a 2.5 m x 4 m pylon at the
    origin, as a submap seen from `origin` (the world frame is the submap's)."""
    parts = [np.column_stack((np.arange(*wall_x, 0.1), np.full(int(round((wall_x[1] - wall_x[0]) / 0.1)), 15.0)))]
    y = np.arange(3.0, 7.0, 0.1)
    for face in faces:
        parts.append(np.column_stack((np.full(len(y), -1.25 if face == "west" else 1.25), y)))
    pts = np.concatenate(parts)
    pts = pts + rng.normal(0.0, 0.02, pts.shape)
    return Submap(pts, unit_rows(np.asarray(origin) - pts))


def test_the_far_face_of_a_pylon_is_not_the_near_face_another_sensor_saw():
    """Along a straight wall only the pylon fixes the position. The LiDAR saw its east face, the sonar its west
    face: without the sides the registration slides the west face onto the east one (2.5 m off, well conditioned
    and full overlap); with them the two faces are not one surface, the overlap drops to the wall's share and the
    fit says it does not know the position along the wall. Where both saw the same face it finds the truth."""
    rng = np.random.default_rng(2)
    cfg = RegistrationConfig(overlap_min=0.55, ambiguity_max=None)
    lidar = _pylon_by_a_wall(rng, ["east"], (-40.0, 40.0), (8.0, 5.0))
    sonar = _pylon_by_a_wall(rng, ["west"], (-15.0, 10.0), (-8.0, 5.0))
    blind = register(sonar.points, lidar.points, cfg)
    assert blind.pose[0] == pytest.approx(2.5, abs=0.2) and abs(blind.pose[1]) < 0.1
    assert blind.overlap > 0.95 and blind.conditioning > 0.01
    sided = register(sonar, lidar, cfg)
    wall_share = 250 / (250 + 40)
    assert sided.overlap == pytest.approx(wall_share, abs=0.03) and sided.conditioning < 0.1 * blind.conditioning
    assert register(sonar, lidar, cfg.model_copy(update={"facing_line_ratio_max": None})).overlap > 0.95
    same_side = _pylon_by_a_wall(rng, ["east"], (-10.0, 15.0), (8.0, 5.0))
    seen = register(same_side, lidar, cfg)
    assert math.hypot(*seen.pose[:2]) < 0.1 and seen.overlap > 0.95 and seen.conditioning > 0.01
