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
def _cell(grid: Grid, coordinate: float) -> int:
    """The voxel index of a coordinate (m)."""
    return math.floor(coordinate / grid[0])


@numba.njit(cache=True, inline="always")
def _layer(grid: Grid, z: float) -> int:
    """The height layer of a z (m): below the water the bottom one, above ``height_m`` the top one."""
    return min(max(_cell(grid, z), 0), grid[2] - 1)


@numba.njit(cache=True, inline="always")
def _voxel(grid: Grid, i: int, j: int, k: int) -> tuple[int, int]:
    """Voxel (i, j, k)'s key ((i, j) packed in one int64) and flat slot index."""
    n, layers = grid[1], grid[2]
    return (i << 32) ^ (j & 0xFFFFFFFF), ((i % n) * n + j % n) * layers + k


@numba.njit(cache=True, inline="always")
def _slot(grid: Grid, x: float, y: float, z: float) -> tuple[int, int]:
    """A point's voxel key and flat slot index."""
    return _voxel(grid, _cell(grid, x), _cell(grid, y), _layer(grid, z))


@numba.njit(cache=True)
def observe_hits(grid: Grid, xyz: NDArray[np.float64], t_s: float, gap_s: float, margin_m: float) -> None:
    """Record a hit at ``t_s`` in every voxel that a point of ``xyz`` (N, 3) lies in or within ``margin_m`` of (at
    most eight where a point sits near a corner, ``margin_m`` below half a voxel): a voxel hit again within
    ``gap_s`` keeps the start of its run (``first``), any other starts a run now."""
    key, first, last = grid[3], grid[4], grid[5]
    capacity = xyz.shape[0] * (8 if margin_m > 0.0 else 1)
    slots = np.empty(capacity, np.int64)
    keys = np.empty(capacity, np.int64)
    run = np.empty(capacity, np.float64)
    count = 0
    for p in range(xyz.shape[0]):
        x, y, z = xyz[p, 0], xyz[p, 1], xyz[p, 2]
        for i in range(_cell(grid, x - margin_m), _cell(grid, x + margin_m) + 1):
            for j in range(_cell(grid, y - margin_m), _cell(grid, y + margin_m) + 1):
                for k in range(_layer(grid, z - margin_m), _layer(grid, z + margin_m) + 1):
                    kp, s = _voxel(grid, i, j, k)
                    slots[count], keys[count] = s, kp
                    run[count] = first[s] if key[s] == kp and t_s - last[s] <= gap_s else t_s
                    count += 1
    for h in range(count):
        s = slots[h]
        first[s], last[s], key[s] = run[h], t_s, keys[h]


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
