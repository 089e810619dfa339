"""Which LiDAR returns are fixed structure: voxels of the odometry frame that have held returns long enough.

A moving hull sweeps across a voxel in about (hull length + voxel) / speed seconds and then leaves it; a pier, a
seawall or a moored hull keeps returning from the same voxel for as long as it is in view. A voxel is *confirmed*
once it has been hit without a gap longer than ``gap_s`` for at least ``confirm_s`` seconds. Only confirmed
voxels' points go into the odometry's local map and the loop-closure submaps, so a boat never becomes a
registration target and never drags the odometry along with it.

The voxels live in a fixed-size toroidal array (the slot of voxel (i, j, k) is (i mod n, j mod n, k), each slot
keeping its voxel's (i, j)), sized to span twice the LiDAR's range: memory and cost do not grow with the mission.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class StaticVoxels:
    """Hit history of voxels (``voxel_m`` cubes) around the vehicle; ``observe`` a scan, ask ``confirmed``.

    Points are (N, 3) in the odometry frame, z up from the water; heights are binned up to ``height_m`` (higher
    points share the top layer).
    """

    def __init__(self, voxel_m: float, confirm_s: float, gap_s: float, range_m: float, height_m: float = 30.0) -> None:
        if voxel_m <= 0 or confirm_s < 0 or gap_s <= 0 or range_m <= 0 or height_m <= 0:
            raise ValueError("voxel_m, gap_s, range_m and height_m must be > 0 and confirm_s >= 0")
        self.voxel_m = voxel_m
        self.confirm_s = confirm_s
        self.gap_s = gap_s
        self.n = math.ceil(2.0 * range_m / voxel_m) + 2  # slots across: no two voxels in range share one
        self.layers = math.ceil(height_m / voxel_m)
        size = self.n * self.n * self.layers  # flat: slot = (i mod n, j mod n, k) in C order
        self._first = np.full(size, np.inf)  # start of the current run of hits (s)
        self._last = np.full(size, -np.inf)  # latest hit (s)
        self._key = np.full(size, -1, dtype=np.int64)  # the voxel (i, j) a slot holds, as one int64

    def _slots(self, xyz: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Each point's voxel key (i, j packed in one int64) and flat slot index."""
        ij = np.floor(xyz[:, :2] / self.voxel_m).astype(np.int64)
        k = np.clip(np.floor(xyz[:, 2] / self.voxel_m).astype(np.int64), 0, self.layers - 1)
        key = (ij[:, 0] << 32) ^ (ij[:, 1] & 0xFFFFFFFF)
        slot = ((ij[:, 0] % self.n) * self.n + ij[:, 1] % self.n) * self.layers + k
        return key, slot

    def observe(self, xyz: FloatArray, t_s: float) -> None:
        """Record that the voxels of points ``xyz`` were hit at time ``t_s`` (times must not go back)."""
        if not len(xyz):
            return
        key, slot = self._slots(xyz)
        same = (self._key[slot] == key) & (t_s - self._last[slot] <= self.gap_s)
        # every point of one voxel sees the same old state, so duplicate slots write the same values
        self._first[slot] = np.where(same, self._first[slot], t_s)
        self._last[slot] = t_s
        self._key[slot] = key

    def confirmed(self, xyz: FloatArray, t_s: float) -> BoolArray:
        """(N,) True where the point's voxel has been hit without a gap for ``confirm_s`` up to ``t_s``."""
        if not len(xyz):
            return np.zeros(0, dtype=bool)
        key, slot = self._slots(xyz)
        held: BoolArray = self._key[slot] == key
        out: BoolArray = held & (t_s - self._last[slot] <= self.gap_s) & (t_s - self._first[slot] >= self.confirm_s)
        return out
