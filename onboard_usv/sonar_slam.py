"""The single-robot sonar SLAM baseline: one AUV's DVL-odometry chain plus sonar-to-sonar loop closures.

The USV's loop closer (candidates near the estimate, registration around it, the gates, PCM with the odometry
check for intra-robot closures) over a ``MergedGraph`` anchored on the AUV itself, fed with the keyframe
messages the AUV makes, as BRUCE-style single-robot SLAM would run on board.
"""

from __future__ import annotations

from onboard_usv.candidates import Place
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.loop_closer import LoopCloser
from onboard_usv.sonar import sonar_points
from onboard_usv.submaps import Submap, build_submap, window_anchor
from protocol.geometry import FloatArray, Pose2
from protocol.message import KeyframeMessage
from protocol.timings import Timings
from protocol.trajectory import Trajectory


class SonarSlam:
    """``add(message)`` per keyframe; ``estimate()`` is the AUV's trajectory in its own frame."""

    def __init__(self, robot: str, cfg: UsvConfig) -> None:
        self.robot = robot
        self.cfg = cfg
        self.graph = MergedGraph(cfg.graph, anchor=robot)
        self.timings = Timings()
        self.closer = LoopCloser.revisits(robot, cfg, self.graph, self._submap, self.timings)
        self._indices: list[int] = []
        self._poses: list[Pose2] = []
        self._points: list[FloatArray] = []
        self._submaps: list[Submap] = []

    def _submap(self, robot: str, pos: int) -> Submap:
        return self._submaps[pos]

    def add(self, msg: KeyframeMessage) -> None:
        x, y, _, _, _, yaw = msg.pose
        self._indices.append(msg.keyframe_index)
        self._poses.append((x, y, yaw))
        self._points.append(sonar_points(msg, self.cfg.submaps))
        sm, n = self.cfg.submaps, len(self._poses)
        lo = max(0, n - 1 - sm.sonar_window)
        self._submaps.append(build_submap(self._poses[lo:], self._points[lo:], n - 1 - lo, sm.sonar_window, sm.cell_m))
        k, offset = window_anchor(self._poses[lo:], sm.closure_anchor)
        self.graph.add_auv_keyframe(self.robot, msg.keyframe_index, msg.stamp, (x, y, yaw), msg.covariance_matrix())
        self.closer.add_source(Place(self.robot, msg.keyframe_index, msg.stamp, yaw, self._indices[lo + k], offset), msg.stamp)
        self.graph.update()

    def estimate(self) -> Trajectory | None:
        return self.graph.estimate().get(self.robot)
