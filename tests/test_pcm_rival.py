"""The rival clique: the best-supported frame offset that competes with the kept one, and the loop closer's
refusal to join two frames while such a rival is nearly as well supported."""

from __future__ import annotations

import numpy as np

from benchmarks.bench_registration import make_case
from onboard_usv.candidates import Place
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.loop_closer import LoopCloser
from onboard_usv.pcm import rival_clique
from onboard_usv.submaps import Submap
from protocol.timings import Timings
from tests.helpers.scenes import seen_from_keyframe


def _blocks(sizes: list[int]) -> np.ndarray:
    """Consistency of disjoint cliques of the given sizes, in order."""
    n = sum(sizes)
    adj = np.zeros((n, n), dtype=bool)
    start = 0
    for s in sizes:
        adj[start : start + s, start : start + s] = True
        start += s
    return adj


def test_the_rival_is_the_largest_clique_that_agrees_with_no_kept_closure() -> None:
    adj = _blocks([4, 3, 2])
    assert rival_clique(adj, [0, 1, 2, 3]) == [4, 5, 6]
    assert rival_clique(adj, [4, 5, 6]) == [0, 1, 2, 3]
    # closure 7 (in the 2-clique) also agrees with kept closure 0: it is the kept offset's fringe, not a rival
    adj[7, 0] = adj[0, 7] = True
    adj[8, 4] = adj[4, 8] = True
    assert rival_clique(adj, [0, 1, 2, 3]) == [4, 5, 6]
    assert rival_clique(adj, [0, 1, 2, 3, 4, 5, 6]) == []
    assert rival_clique(np.zeros((0, 0), dtype=bool), []) == []
    assert rival_clique(adj, []) == [0, 1, 2, 3]


def _aliased(rival_ratio: float | None, pcm: bool = True) -> LoopCloser:
    """Two source places 40 keyframes apart (independent submaps), each registered against five LiDAR keyframes
    at one place: three of them hold the scene where it is, two hold it shifted 20 m (a repeated structure seen
    from its other instance). Both places back both frame offsets: 6 closures against 4 from the same places."""
    case = make_case(0)
    cfg = UsvConfig()
    cfg = cfg.model_copy(
        update={
            "registration": cfg.registration.model_copy(
                update={"overlap_min": 0.55, "ambiguity_max": None, "budget_burst_s": 1000.0}  # every candidate at once
            ),
            "candidates": cfg.candidates.model_copy(update={"min_sonar_points": 1}),
            "pcm": cfg.pcm.model_copy(update={"rival_ratio": rival_ratio, "enabled": pcm}),
        }
    )
    shifted = case.target + np.array([20.0, 0.0])
    graph = MergedGraph(cfg.graph, anchor="usv")

    def submap(robot: str, pos: int) -> Submap:
        if robot != "usv":
            return seen_from_keyframe(case.source)
        return seen_from_keyframe(case.target if pos < 3 else shifted)

    closer = LoopCloser("usv", cfg, graph, submap, Timings())
    closer.add_robot("auv1")
    for i in range(5):
        graph.add_usv_keyframe(i, float(i), (0.0, 0.0, 0.0))
        closer.add_target(Place("usv", i, float(i), None), float(i))
    for k, index in enumerate((0, 40)):
        graph.add_auv_keyframe("auv1", index, 5.0 + k, (0.0, 0.0, 0.0))
        closer.add_source(Place("auv1", index, 5.0 + k, None), 50.0 + 10.0 * k)
        graph.update()
    assert closer.stats.gate_passed == 10 and not any(a.guided for a in closer.attempts)
    return closer


def test_an_alias_backed_by_the_same_places_keeps_the_frames_apart() -> None:
    plain = _aliased(None)
    assert plain.graph.is_merged("auv1") and len(plain.kept["auv1"]) == 6
    assert {a.target.index for a in plain.kept["auv1"]} == {0, 1, 2}
    guarded = _aliased(1.5)  # 2 places back the kept offset, 2 the rival: not 1.5 times as many
    assert not guarded.graph.is_merged("auv1") and guarded.kept["auv1"] == []
    assert guarded.graph.merges.get("auv1", 0) == 0


def test_without_pcm_there_is_no_rival_test_and_every_gated_closure_is_kept() -> None:
    closer = _aliased(1.5, pcm=False)  # the ablation's cases without PCM, the rival ratio left at its setting
    assert closer.graph.is_merged("auv1") and len(closer.kept["auv1"]) == 10
