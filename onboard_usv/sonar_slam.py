"""The single-robot sonar SLAM baseline: one AUV's DVL-odometry chain plus sonar-to-sonar loop closures.

It is the same machinery as the merged graph — submaps, registration, the overlap gate, PCM (with the
odometry check for intra-robot closures) and ``MergedGraph`` anchored on the AUV itself — fed with the
keyframe messages the AUV makes, as BRUCE-style single-robot SLAM would run on board.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from onboard_usv.config import UsvConfig
from onboard_usv.graph import LoopClosure, MergedGraph
from onboard_usv.pcm import Closure, pcm_select
from onboard_usv.registration import register
from onboard_usv.sonar import sonar_points
from onboard_usv.submaps import build_submap
from protocol.geometry import se2_between
from protocol.message import KeyframeMessage

FloatArray = NDArray[np.float64]


@dataclass(slots=True)
class _Keyframe:
    index: int
    stamp: float
    own: tuple[float, float, float]
    points: FloatArray


class SonarSlam:
    """``add(message)`` per keyframe; ``estimate()`` gives (index, stamp, x, y, theta) rows in the AUV's frame."""

    def __init__(self, robot: str, cfg: UsvConfig) -> None:
        self.robot = robot
        self.cfg = cfg
        self.graph = MergedGraph(cfg.graph, anchor=robot)
        self.keyframes: list[_Keyframe] = []
        self._submaps: list[FloatArray] = []
        self._candidates: list[tuple[Closure, LoopClosure]] = []
        self.tried = 0
        self.kept = 0

    def add(self, msg: KeyframeMessage) -> None:
        x, y, _, _, _, yaw = msg.pose
        kf = _Keyframe(msg.keyframe_index, msg.stamp, (x, y, yaw), sonar_points(msg))
        self.keyframes.append(kf)
        self.graph.add_auv_keyframe(self.robot, kf.index, kf.stamp, kf.own, msg.covariance_matrix())
        w = self.cfg.submaps.sonar_window
        lo = max(0, len(self.keyframes) - 1 - w)
        kfs = self.keyframes[lo:]
        self._submaps.append(build_submap([k.own for k in kfs], [k.points for k in kfs], len(kfs) - 1, w, self.cfg.submaps.cell))
        if self._close_loops(len(self.keyframes) - 1):
            self._select()
        self.graph.update()

    def _close_loops(self, pos: int) -> bool:
        """Register keyframe ``pos``'s submap against older, non-overlapping ones near its current estimate."""
        source = self._submaps[pos]
        if len(source) < self.cfg.candidates.min_sonar_points:
            return False
        est = {int(i): tuple(p) for i, p in zip(*self._estimate_arrays(), strict=True)}
        here = est[self.keyframes[pos].index]
        older = [j for j in range(pos - self.cfg.submaps.sonar_window - 1) if len(self._submaps[j]) >= self.cfg.candidates.min_sonar_points]
        near = sorted(older, key=lambda j: np.hypot(est[self.keyframes[j].index][0] - here[0], est[self.keyframes[j].index][1] - here[1]))
        found = False
        for j in near[: self.cfg.candidates.k]:
            there = est[self.keyframes[j].index]
            if np.hypot(there[0] - here[0], there[1] - here[1]) > self.cfg.candidates.merged_radius:
                break
            guess = se2_between(there, here)
            res = register(source, self._submaps[j], self.cfg.registration, initial_guess=guess)
            self.tried += 1
            if not res.success:
                continue
            a, b = self.keyframes[j].index, self.keyframes[pos].index
            cov = np.linalg.inv(res.information + 1e-9 * np.eye(3))
            self._candidates.append((Closure(self.robot, a, self.robot, b, gtsam.Pose2(*res.pose), cov), LoopClosure(self.robot, a, self.robot, b, gtsam.Pose2(*res.pose), res.information)))
            found = True
        return found

    def _estimate_arrays(self) -> tuple[NDArray[np.int64], FloatArray]:
        tr = self.graph.estimate()[self.robot]
        return tr.index, tr.pose

    def _select(self) -> None:
        result = pcm_select([c for c, _ in self._candidates], {self.robot: self.graph.odometry_chain(self.robot)}, self.cfg.pcm)
        kept = [self._candidates[k][1] for k in result.kept_indices]
        self.kept = len(kept)
        self.graph.set_closures(self.robot, self.robot, kept)

    def estimate(self) -> list[tuple[int, float, float, float, float]]:
        return self.graph.estimate()[self.robot].rows() if self.keyframes else []
