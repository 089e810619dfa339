import math

import numpy as np
import pytest

from benchmarks.bench_registration import make_case, pose_error
from onboard_usv import correlative
from onboard_usv.registration import register, search_points, search_window
from onboard_usv.registration_config import RegistrationConfig
from protocol.errors import WaterlineError
from protocol.geometry import se2_compose, se2_inverse, transform_points_2d

CFG = RegistrationConfig(overlap_min=0.55)  # the lineage gate: these scenes carry 20-30 % outliers on purpose


def _grids(target):
    return correlative.ScoreGrids(target, CFG.cell, CFG.score_radius, CFG.translation_levels)


@pytest.mark.parametrize(
    ("seed", "outliers", "noise"), [(0, 0.25, 0.07), (3, 0.2, 0.05), (4, 0.3, 0.1), (7, 0.25, 0.1)]
)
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
    assert window.centre_hi[0] - window.centre_lo[0] == pytest.approx(2 * CFG.search_radius)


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
            r, x, y = (a.ravel() for a in np.meshgrid(np.arange(r0, r0 + 2**m), np.arange(x0, x0 + 2**k), np.arange(y0, y0 + 2**k), indexing="ij"))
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
    with pytest.raises(WaterlineError):
        register(np.full((50, 2), np.nan), np.zeros((50, 2)), CFG)


def test_a_search_grid_too_large_is_refused():
    rng = np.random.default_rng(0)
    target = rng.uniform(-50_000, 50_000, (100, 2))
    uncropped = CFG.model_copy(update={"target_radius_m": None, "keyframe_distance_m": None})
    with pytest.raises(WaterlineError, match="too large"):
        register(rng.uniform(-10, 10, (100, 2)), target, uncropped)
