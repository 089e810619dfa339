"""The USV's own revisits (usv.usv_revisits): LiDAR-to-LiDAR closures where it passes its first keyframes again take
the heading drift of its odometry out of the lap's end."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from onboard_usv.candidates import Place
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.loop_closer import LoopCloser
from onboard_usv.submaps import Submap
from protocol.geometry import FloatArray
from protocol.timings import Timings
from tests.helpers.scenes import scene_points, submap_at

N = 56  # keyframes 3 m apart on a 20 m circle: the lap closes after 42


def _lap(revisits: bool) -> tuple[MergedGraph, LoopCloser | None, list[gtsam.Pose2]]:
    cfg = UsvConfig()
    world = scene_points()
    step = 3.0 / 20.0  # rad per keyframe
    truth = [gtsam.Pose2(20.0 * math.cos(k * step), -15.0 + 20.0 * math.sin(k * step), k * step + math.pi / 2) for k in range(N)]
    odom = [truth[0]]
    for a, b in zip(truth, truth[1:]):
        odom.append(odom[-1].compose(a.between(b)).compose(gtsam.Pose2(0.0, 0.0, 0.003)))  # 7 degrees over the lap
    graph = MergedGraph(cfg.graph, anchor="usv")
    submaps: dict[int, Submap] = {}
    closer = LoopCloser.revisits("usv", cfg, graph, lambda r, pos: submaps[pos], Timings(), sonar=False) if revisits else None
    for k in range(N):
        # the heading sigma per step admits the drift over the lap (0.003 rad per step) at PCM's odometry check
        graph.add_usv_keyframe(k, 3.0 * k, (odom[k].x(), odom[k].y(), odom[k].theta()), (0.02, 0.02, 0.01))
        submaps[k] = submap_at(world, truth[k], radius_m=45.0)
        if closer is not None:
            closer.add_source(Place("usv", k, 3.0 * k, truth[k].theta()), 3.0 * k)
        graph.update()
    return graph, closer, truth


def _errors(graph: MergedGraph, truth: list[gtsam.Pose2]) -> FloatArray:
    est = graph.estimate()["usv"].xy
    errors: FloatArray = np.hypot(*(est - np.array([[p.x(), p.y()] for p in truth])).T)
    return errors


def test_the_usvs_revisits_close_its_lap() -> None:
    plain, _, truth = _lap(False)
    corrected, closer, _ = _lap(True)
    assert closer is not None and closer.kept["usv"]
    assert all(a.guided for a in closer.kept["usv"])  # proposed and registered around the estimate
    assert min(a.source.index - a.target.index for a in closer.kept["usv"]) > UsvConfig().submaps.sonar_window
    end = slice(42, N)
    assert _errors(plain, truth)[end].mean() > 1.5
    assert _errors(corrected, truth)[end].mean() < 0.3 * _errors(plain, truth)[end].mean()
