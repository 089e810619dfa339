"""The one loop-closure type: a relative pose between two robots' keyframes (or one robot's two keyframes)."""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from protocol.geometry import FloatArray


@dataclass(frozen=True)
class Closure:
    """``pose`` of keyframe (robot_b, index_b) in the frame of keyframe (robot_a, index_a), with the covariance of
    that pose (3x3 for ``gtsam.Pose2``, 6x6 for ``gtsam.Pose3``, GTSAM's tangent order). PCM checks closures with
    their covariance; the graph weighs a closure by it when ``graph.closure_noise`` is ``information``, else by
    ``graph.registration_sigmas`` (then it may be None)."""

    robot_a: str
    index_a: int
    robot_b: str
    index_b: int
    pose: gtsam.Pose2 | gtsam.Pose3
    covariance: FloatArray | None = None
    _identity: tuple[object, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cov = b"" if self.covariance is None else np.asarray(self.covariance, dtype=float).tobytes()
        pose = tuple(np.asarray(self.pose.matrix()).ravel())
        object.__setattr__(self, "_identity", (self.robot_a, self.index_a, self.robot_b, self.index_b, pose, cov))

    def identity(self) -> tuple[object, ...]:
        """What makes two closures the same factor (computed once: the closure is immutable)."""
        return self._identity
