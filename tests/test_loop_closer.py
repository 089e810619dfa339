"""The loop closer on one synthetic candidate pair: the closure it hands PCM and the graph carries the
registration's covariance plus the configured accuracy floor."""

from __future__ import annotations

import numpy as np

from benchmarks.bench_registration import make_case
from onboard_usv.candidates import Place
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.loop_closer import LoopCloser
from protocol.timings import Timings
from tests.helpers.scenes import seen_from_keyframe


def _closure_covariance(accuracy_sigmas: tuple[float, float, float]) -> np.ndarray:
    case = make_case(0)
    cfg = UsvConfig()
    cfg = cfg.model_copy(
        update={
            "registration": cfg.registration.model_copy(
                update={"overlap_min": 0.55, "ambiguity_max": None, "accuracy_sigmas": accuracy_sigmas}
            ),
            "candidates": cfg.candidates.model_copy(update={"min_sonar_points": 1}),
        }
    )
    graph = MergedGraph(cfg.graph, anchor="usv")
    graph.add_usv_keyframe(0, 0.0, (0.0, 0.0, 0.0))
    graph.add_auv_keyframe("auv1", 0, 0.0, (0.0, 0.0, 0.0))
    submaps = {("usv", 0): seen_from_keyframe(case.target), ("auv1", 0): seen_from_keyframe(case.source)}
    closer = LoopCloser("usv", cfg, graph, lambda robot, pos: submaps[(robot, pos)], Timings())
    closer.add_robot("auv1")
    closer.add_target(Place("usv", 0, 0.0, None), 0.0)
    closer.add_source(Place("auv1", 0, 0.0, None), 10.0)
    assert closer.stats.registrations == 1 and closer.stats.gate_passed == 1
    att = closer.attempts[0]
    assert 0.0 < att.ambiguity < 1.0 and 0.0 < att.conditioning <= 1.0 and 0.0 < att.target_overlap <= 1.0
    (closure,) = closer.closures["auv1"]
    assert closure.covariance is not None
    return np.asarray(closure.covariance)


def test_the_accuracy_floor_is_added_to_the_fit_covariance() -> None:
    plain = _closure_covariance((0.0, 0.0, 0.0))
    floored = _closure_covariance((0.4, 0.3, 0.05))
    np.testing.assert_allclose(floored - plain, np.diag([0.16, 0.09, 0.0025]), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(plain) > 0.0)


def test_independent_submaps_share_no_keyframe() -> None:
    from onboard_usv.loop_closer import independent_submaps

    assert independent_submaps([], 30) == 0
    assert independent_submaps([45, 45, 45, 45], 30) == 1  # one submap matched to several LiDAR keyframes
    assert independent_submaps([42, 44, 42], 30) == 1  # overlapping windows
    assert independent_submaps([10, 41, 72], 30) == 3
    assert independent_submaps([10, 40, 71, 100], 30) == 2  # 40 shares keyframe 10 with the first submap
    assert independent_submaps([100, 10, 41], 30) == 3  # order of arrival does not matter


def _repeated_hypothesis(min_independent: int) -> LoopCloser:
    """One sonar submap registered against three LiDAR keyframes at the same place: three mutually consistent
    closures that are one registration hypothesis."""
    case = make_case(0)
    cfg = UsvConfig()
    cfg = cfg.model_copy(
        update={
            "registration": cfg.registration.model_copy(update={"overlap_min": 0.55, "ambiguity_max": None}),
            "candidates": cfg.candidates.model_copy(update={"min_sonar_points": 1}),
            "pcm": cfg.pcm.model_copy(update={"min_independent_submaps": min_independent}),
        }
    )
    graph = MergedGraph(cfg.graph, anchor="usv")
    closer = LoopCloser(
        "usv", cfg, graph, lambda robot, pos: seen_from_keyframe(case.target if robot == "usv" else case.source), Timings()
    )
    closer.add_robot("auv1")
    for i in range(3):
        graph.add_usv_keyframe(i, float(i), (0.0, 0.0, 0.0))
        closer.add_target(Place("usv", i, float(i), None), float(i))
    graph.add_auv_keyframe("auv1", 0, 3.0, (0.0, 0.0, 0.0))
    closer.add_source(Place("auv1", 0, 3.0, None), 30.0)
    graph.update()
    assert closer.stats.gate_passed == 3
    return closer


def test_one_submap_against_several_lidar_keyframes_does_not_merge() -> None:
    alone = _repeated_hypothesis(3)
    assert not alone.graph.is_merged("auv1") and alone.kept["auv1"] == []
    counted_once = _repeated_hypothesis(1)
    assert counted_once.graph.is_merged("auv1") and len(counted_once.kept["auv1"]) == 3


def test_a_closure_is_carried_to_the_keyframes_its_places_anchor() -> None:
    """A registration between two submap frames (keyframes i and j), carried through the places' anchor offsets,
    is the pose between the anchor keyframes; its covariance moves with the source offset's adjoint (a perturbation
    of the registered pose is the same perturbation of the carried one seen from the anchor)."""
    import gtsam

    from onboard_usv.loop_closer import anchored

    rng = np.random.default_rng(7)
    truth = {name: gtsam.Pose2(*rng.uniform(-20, 20, 2), rng.uniform(-3, 3)) for name in ("tm", "tj", "sm", "si")}

    def between(a: str, b: str) -> tuple[float, float, float]:
        p = truth[a].between(truth[b])
        return (p.x(), p.y(), p.theta())

    source = Place("auv1", 40, 0.0, None, 25, between("sm", "si"))
    target = Place("usv", 9, 0.0, None, 8, between("tm", "tj"))
    a = rng.normal(size=(3, 3))
    cov = a @ a.T + np.eye(3)
    c = anchored(source, target, between("tj", "si"), cov)
    assert (c.robot_a, c.index_a, c.robot_b, c.index_b) == ("usv", 8, "auv1", 25)
    assert c.pose.equals(truth["tm"].between(truth["sm"]), 1e-9)
    # the Jacobian of the carried pose (local coordinates) with respect to the registered one's, by differences
    registered = gtsam.Pose2(*between("tj", "si"))
    jac = np.empty((3, 3))
    for k in range(3):
        step = registered.retract(1e-6 * np.eye(3)[k])
        carried = anchored(source, target, (step.x(), step.y(), step.theta()), cov).pose
        jac[:, k] = c.pose.localCoordinates(carried) / 1e-6
    assert c.covariance is not None
    np.testing.assert_allclose(c.covariance, jac @ cov @ jac.T, rtol=1e-4, atol=1e-6)
    assert not np.allclose(jac, np.eye(3), atol=0.1)  # the offsets rotate and shift the frame: not the identity
