"""Exact nearest neighbours on a uniform grid of cells (compiled loops, numba): within a fixed radius, and each
cloud point's k nearest.

ICP and the overlap measures ask one thing of a 2-D cloud: for each query point, its nearest cloud point closer
than a radius of about a metre. A KD-tree answers it with a per-query overhead that dominates at the sizes of a
registration (a thousand queries on a thousand points); bucketing the cloud into cells and looking only at the
cells within reach answers the same question (the same neighbour and distance, and none beyond the radius:
strictly closer, as scipy's ``cKDTree.query(..., distance_upper_bound=...)``) in a fraction of the time. The
target's line normals need each point's k nearest: rings of cells outward from its own, until no farther ring
can hold a nearer point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from protocol.geometry import FloatArray

IntArray = NDArray[np.int64]
# what the compiled loops read of a grid: sorted points, their cloud indices, cell starts, origin x, y, cell, nx, ny
Cells = tuple[FloatArray, IntArray, IntArray, float, float, float, int, int]
MAX_CELLS = 1 << 22  # a sparse cloud over a huge extent gets larger cells rather than a huge index


@dataclass(frozen=True)
class NeighbourGrid:
    """A 2-D cloud bucketed into square cells: the points sorted by cell, and where each cell's run starts."""

    sorted_xy: FloatArray  # (M, 2), the cloud's points in cell order
    order: IntArray  # (M,) the index in the cloud of each sorted point (what the queries return)
    starts: IntArray  # (nx * ny + 1,) cell c's points are sorted_xy[starts[c]:starts[c + 1]], c = iy * nx + ix
    origin: tuple[float, float]
    cell_m: float
    shape: tuple[int, int]  # (nx, ny)

    @classmethod
    def build(cls, points: FloatArray, cell_m: float) -> NeighbourGrid:
        """Bucket ``points`` (M, 2) into cells of ``cell_m`` (enlarged when the extent would need more than
        ``MAX_CELLS``); the queries' radius is best about one cell."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            lo, extent = np.zeros(2), np.zeros(2)
        else:
            lo, extent = pts.min(axis=0), np.ptp(pts, axis=0)
        cell = float(cell_m)
        while math.prod(int(e // cell) + 1 for e in extent) > MAX_CELLS:
            cell *= 2.0
        nx, ny = (int(e // cell) + 1 for e in extent)
        # the cells as the queries compute them (a division, then its floor)
        ix = np.minimum(np.floor((pts[:, 0] - lo[0]) / cell).astype(np.int64), nx - 1)
        iy = np.minimum(np.floor((pts[:, 1] - lo[1]) / cell).astype(np.int64), ny - 1)
        cells = iy * nx + ix
        order = np.argsort(cells, kind="stable")
        starts = np.zeros(nx * ny + 1, np.int64)
        np.cumsum(np.bincount(cells, minlength=nx * ny), out=starts[1:])
        return cls(np.ascontiguousarray(pts[order]), order, starts, (float(lo[0]), float(lo[1])), cell, (nx, ny))

    @property
    def cells(self) -> Cells:
        """The grid as the compiled loops take it."""
        return (self.sorted_xy, self.order, self.starts, *self.origin, self.cell_m, *self.shape)

    @property
    def nbytes(self) -> int:
        return self.sorted_xy.nbytes + self.order.nbytes + self.starts.nbytes

    def own_neighbours(self, k: int) -> IntArray:
        """(M, k) the indices of each cloud point's ``k`` nearest cloud points (itself first), nearest first (of equally
        near ones the first in the cloud's order), as ``cKDTree(points).query(points, k)`` finds them; ``k`` at most
        the number of points."""
        if not 1 <= k <= len(self.order):
            raise ValueError(f"k = {k} neighbours of a cloud of {len(self.order)} points")
        return _own_neighbours(self.cells, k)

    def query(self, queries: FloatArray, radius_m: float) -> tuple[FloatArray, IntArray]:
        """For each query point, the distance to its nearest point and that point's index, for points strictly
        closer than ``radius_m``; ``inf`` and ``len(points)`` where there is none (as ``cKDTree.query``)."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 2)
        return _nearest(q, self.cells, radius_m)


@numba.njit(cache=True)
def nearest_one(px: float, py: float, cells: Cells, reach: int, r2: float) -> tuple[int, float]:
    """The position in cell order of the point nearest (px, py) with squared distance below ``r2``, and that
    squared distance; (-1, r2) when there is none. ``reach``: cells to look at on each side, ceil(radius / cell);
    of equally near points the first of the cloud's order."""
    xy, order, starts, x0, y0, cell, nx, ny = cells
    fx, fy = (px - x0) / cell, (py - y0) / cell
    if fx < -reach - 1 or fy < -reach - 1 or fx > nx + reach or fy > ny + reach:
        return -1, r2  # no cell within reach (and no integer overflow for far points)
    cx, cy = int(math.floor(fx)), int(math.floor(fy))
    best, arg = r2, -1
    for jy in range(max(cy - reach, 0), min(cy + reach, ny - 1) + 1):
        for jx in range(max(cx - reach, 0), min(cx + reach, nx - 1) + 1):
            c = jy * nx + jx
            for k in range(starts[c], starts[c + 1]):
                dx, dy = xy[k, 0] - px, xy[k, 1] - py
                d2 = dx * dx + dy * dy
                if d2 < best or (d2 == best and arg >= 0 and order[k] < order[arg]):
                    best, arg = d2, k
    return arg, best


@numba.njit(cache=True)
def _nearest(q: FloatArray, cells: Cells, radius: float) -> tuple[FloatArray, IntArray]:
    xy, order = cells[0], cells[1]
    n = len(q)
    dist = np.full(n, np.inf)
    idx = np.full(n, len(xy), np.int64)
    reach = int(math.ceil(radius / cells[5]))
    for i in range(n):
        k, d2 = nearest_one(q[i, 0], q[i, 1], cells, reach, radius * radius)
        if k >= 0:
            dist[i] = math.sqrt(d2)
            idx[i] = order[k]
    return dist, idx


@numba.njit(cache=True)
def _own_neighbours(cells: Cells, k: int) -> IntArray:
    """For each point (in cell order), rings of cells around its own outward until k points are held and the k-th
    is no farther than the next ring can come (ring r + 1 lies at least r cells away)."""
    xy, order, starts, x0, y0, cell, nx, ny = cells
    m = len(xy)
    out = np.empty((m, k), np.int64)
    best_d = np.empty(k)
    best_i = np.empty(k, np.int64)
    for s in range(m):
        px, py = xy[s, 0], xy[s, 1]
        cx = min(int(math.floor((px - x0) / cell)), nx - 1)
        cy = min(int(math.floor((py - y0) / cell)), ny - 1)
        held = 0
        last = max(cx, nx - 1 - cx, cy, ny - 1 - cy)  # the ring that reaches the grid's far corner
        for r in range(last + 1):
            reach = max(r - 1, 0) * cell  # no point of ring r or beyond is nearer than this
            if held == k and best_d[k - 1] < reach * reach:
                break
            for jy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                edge = jy == cy - r or jy == cy + r
                step = 1 if edge else 2 * r
                jx = cx - r
                while jx <= cx + r:
                    if 0 <= jx < nx:
                        c = jy * nx + jx
                        for t in range(starts[c], starts[c + 1]):
                            dx, dy = xy[t, 0] - px, xy[t, 1] - py
                            d2 = dx * dx + dy * dy
                            o = order[t]
                            if held == k and (d2 > best_d[k - 1] or (d2 == best_d[k - 1] and o > best_i[k - 1])):
                                continue
                            j = held if held < k else k - 1
                            while j > 0 and (best_d[j - 1] > d2 or (best_d[j - 1] == d2 and best_i[j - 1] > o)):
                                best_d[j], best_i[j] = best_d[j - 1], best_i[j - 1]
                                j -= 1
                            best_d[j], best_i[j] = d2, o
                            held = min(held + 1, k)
                    jx += step
        out[order[s]] = best_i
    return out
