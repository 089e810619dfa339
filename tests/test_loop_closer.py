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
    submaps = {("usv", 0): case.target, ("auv1", 0): case.source}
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
