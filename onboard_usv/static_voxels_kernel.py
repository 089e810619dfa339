"""Compiled loops of the static-voxel filter (numba): a scan's hits recorded, its points' voxels looked up.

:class:`onboard_usv.static_voxels.StaticVoxels` defines the state (flat toroidal slots holding each voxel's key,
first and latest hit) and the rules; these loops apply them point by point. ``observe`` reads every point's old
state before writing any, as one vectorised update would, so two voxels sharing a slot (beyond the range the
slots are sized for) resolve the same way: the later point's voxel holds the slot.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Grid = tuple[float, int, int, NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]
"""The filter's state: voxel edge (m), slots across, height layers, and per slot the voxel key, first and latest hit."""


@numba.njit(cache=True, inline="always")
def _slot(grid: Grid, x: float, y: float, z: float) -> tuple[int, int]:
    """A point's voxel key ((i, j) packed in one int64) and flat slot index."""
    voxel_m, n, layers = grid[0], grid[1], grid[2]
    i = math.floor(x / voxel_m)
    j = math.floor(y / voxel_m)
    k = min(max(math.floor(z / voxel_m), 0), layers - 1)
    key = (i << 32) ^ (j & 0xFFFFFFFF)
    return key, ((i % n) * n + j % n) * layers + k


@numba.njit(cache=True)
def observe_hits(grid: Grid, xyz: NDArray[np.float64], t_s: float, gap_s: float) -> None:
    """Record a hit at ``t_s`` in the voxel of every point of ``xyz`` (N, 3): a voxel hit again within ``gap_s``
    keeps the start of its run (``first``), any other starts a run now."""
    key, first, last = grid[3], grid[4], grid[5]
    count = xyz.shape[0]
    slots = np.empty(count, np.int64)
    keys = np.empty(count, np.int64)
    run = np.empty(count, np.float64)
    for p in range(count):
        kp, s = _slot(grid, xyz[p, 0], xyz[p, 1], xyz[p, 2])
        slots[p], keys[p] = s, kp
        run[p] = first[s] if key[s] == kp and t_s - last[s] <= gap_s else t_s
    for p in range(count):
        s = slots[p]
        first[s], last[s], key[s] = run[p], t_s, keys[p]


@numba.njit(cache=True)
def confirmed_hits(grid: Grid, xyz: NDArray[np.float64], t_s: float, gap_s: float, confirm_s: float) -> NDArray[np.bool_]:
    """(N,) True where the point's voxel holds a run of hits, none more than ``gap_s`` apart, that began at least
    ``confirm_s`` before ``t_s``."""
    key, first, last = grid[3], grid[4], grid[5]
    out = np.empty(xyz.shape[0], np.bool_)
    for p in range(xyz.shape[0]):
        kp, s = _slot(grid, xyz[p, 0], xyz[p, 1], xyz[p, 2])
        out[p] = key[s] == kp and t_s - last[s] <= gap_s and t_s - first[s] >= confirm_s
    return out
