"""Which LiDAR returns are fixed structure: voxels of the odometry frame that have held returns long enough.

A moving hull sweeps across a voxel in about (hull length + voxel) / speed seconds and then leaves it; a pier, a
seawall or a moored hull keeps returning from the same voxel for as long as it is in view. A voxel is *confirmed*
once it has been hit without a gap longer than ``gap_s`` for at least ``confirm_s`` seconds. Only confirmed
voxels' points go into the odometry's local map and the loop-closure submaps, so a boat never becomes a
registration target and never drags the odometry along with it.

A return within ``margin_m`` of a voxel's face counts as a hit on both sides of it. A wall that lies along a face
(a seawall parallel to the odometry frame's axes) moves from one side to the other with every few centimetres of
the registration's error; counting only the voxel it lands in would break both voxels' runs whenever the error
holds one sign for longer than ``gap_s``, and the wall would drop out of the map for ``confirm_s``.

The voxels live in a fixed-size toroidal array (the slot of voxel (i, j, k) is (i mod n, j mod n, k), each slot
keeping its voxel's (i, j)), sized to span twice the LiDAR's range: memory and cost do not grow with the mission.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from onboard_usv.static_voxels_kernel import Grid, confirmed_hits, observe_hits

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class StaticVoxels:
    """Hit history of voxels (``voxel_m`` cubes) around the vehicle; ``observe`` a scan, ask ``confirmed``.

    Points are (N, 3) in the odometry frame, z up from the water; heights are binned up to ``height_m`` (higher
    points share the top layer). A point hits every voxel within ``margin_m`` (below half a voxel) of it.
    """

    def __init__(
        self, voxel_m: float, confirm_s: float, gap_s: float, range_m: float, height_m: float = 30.0, margin_m: float = 0.0
    ) -> None:
        if voxel_m <= 0 or confirm_s < 0 or gap_s <= 0 or range_m <= 0 or height_m <= 0:
            raise ValueError("voxel_m, gap_s, range_m and height_m must be > 0 and confirm_s >= 0")
        if not 0.0 <= margin_m < 0.5 * voxel_m:
            raise ValueError("margin_m must be >= 0 and below half of voxel_m")
        self.voxel_m = voxel_m
        self.margin_m = margin_m
        self.confirm_s = confirm_s
        self.gap_s = gap_s
        self.n = math.ceil(2.0 * range_m / voxel_m) + 2  # slots across: no two voxels in range share one
        self.layers = math.ceil(height_m / voxel_m)
        size = self.n * self.n * self.layers  # flat: slot = (i mod n, j mod n, k) in C order
        self._first = np.full(size, np.inf)  # start of the current run of hits (s)
        self._last = np.full(size, -np.inf)  # latest hit (s)
        self._key = np.full(size, -1, dtype=np.int64)  # the voxel (i, j) a slot holds, as one int64

    @property
    def _grid(self) -> Grid:
        return (self.voxel_m, self.n, self.layers, self._key, self._first, self._last)

    def observe(self, xyz: FloatArray, t_s: float) -> None:
        """Record that the voxels of points ``xyz`` (and those within ``margin_m``) were hit at time ``t_s`` (times must
        not go back)."""
        observe_hits(self._grid, np.ascontiguousarray(xyz, dtype=np.float64), float(t_s), self.gap_s, self.margin_m)

    def confirmed(self, xyz: FloatArray, t_s: float) -> BoolArray:
        """(N,) True where the point's voxel has been hit without a gap for ``confirm_s`` up to ``t_s``."""
        grid, points = self._grid, np.ascontiguousarray(xyz, dtype=np.float64)
        out: BoolArray = confirmed_hits(grid, points, float(t_s), self.gap_s, self.confirm_s)
        return out
