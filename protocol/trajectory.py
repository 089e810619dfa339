"""The one trajectory type: a robot's poses in time order, as arrays (x, y, z, yaw in one frame)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from protocol.geometry import FloatArray


@dataclass(frozen=True)
class Trajectory:
    """``stamp`` (s, UNIX, in the robot's own clock), position ``xyz`` (m, z up) and ``yaw`` (rad) per pose, in
    one frame; ``index`` the keyframe index of each pose (0..n-1 when the poses are not keyframes')."""

    stamp: FloatArray
    xyz: FloatArray
    yaw: FloatArray
    index: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        n = len(self.stamp)
        if self.xyz.shape != (n, 3) or self.yaw.shape != (n,):
            raise ValueError(f"trajectory: {n} stamps but xyz {self.xyz.shape} and yaw {self.yaw.shape}")
        if len(self.index) != n:
            object.__setattr__(self, "index", np.arange(n, dtype=np.int64))

    @classmethod
    def from_se2(
        cls,
        stamp: Sequence[float] | FloatArray,
        pose: Sequence[Sequence[float]] | FloatArray,
        z: Sequence[float] | FloatArray | float = 0.0,
        index: Sequence[int] | NDArray[np.int64] | None = None,
    ) -> Trajectory:
        """From (x, y, yaw) rows, with a depth per pose (or one for all)."""
        t = np.asarray(stamp, dtype=np.float64).reshape(-1)
        p = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
        zz = np.broadcast_to(np.asarray(z, dtype=np.float64), (len(t),))
        idx = np.zeros(0, dtype=np.int64) if index is None else np.asarray(index, dtype=np.int64).reshape(-1)
        return cls(t, np.column_stack([p[:, 0], p[:, 1], zz]), p[:, 2].copy(), idx)

    @classmethod
    def empty(cls) -> Trajectory:
        return cls.from_se2(np.zeros(0), np.zeros((0, 3)))

    def __len__(self) -> int:
        return len(self.stamp)

    @property
    def xy(self) -> FloatArray:
        return self.xyz[:, :2]

    @property
    def se2(self) -> FloatArray:
        """(n, 3) x, y, yaw."""
        return np.column_stack([self.xyz[:, 0], self.xyz[:, 1], self.yaw])

    def with_z(self, z: FloatArray) -> Trajectory:
        """The same poses at heights ``z`` (m, up)."""
        return Trajectory(self.stamp, np.column_stack([self.xy, np.asarray(z, dtype=np.float64)]), self.yaw, self.index)
