"""Globally optimal 2-D correlative scan matching: branch and bound over (theta, x, y) on a likelihood grid.

The objective (Olson 2009) is the sum, over source points, of a likelihood grid of the target looked up at the
cell each transformed point falls in; the likelihood is 1 - (d / r)^2 at distance d < r from the nearest target
point, quantised to uint8. Poses are a discrete set: rotations theta_i about the source
centroid, translations on the grid's own cells. Over a node (a block of 2^m rotations x a block of 2^k by 2^k
translations) the objective is bounded by looking the points, rotated by the block's middle rotation, up in the
grid max-filtered over the translation block and dilated by the farthest the point can move within the rotation
block (points are grouped in rings by radius, each ring with its own dilation). The bound is admissible, so best-first search returns the exact optimum of the discrete objective, the
same pose `exhaustive_search` finds by scoring every (theta, x, y).

The target's likelihood grid and its max-filtered copies depend on the target alone (`ScoreGrids`, built once
per target); a search (`build_problem`) takes from them the block its window and source can reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import signal

from onboard_usv.correlative_kernel import best_first, node_bounds, nodes_within
from protocol.errors import WaterlineError
from protocol.geometry import FloatArray

IntArray = NDArray[np.int64]

MAX_PYRAMID_CELLS = 2**28  # keeps the pyramid under 256 MB and its offsets within int32


@dataclass(frozen=True)
class SearchWindow:
    """The discrete pose set: source-centroid positions in a box (target frame) and rotations theta0 + i*step."""

    centre_lo: tuple[float, float]
    centre_hi: tuple[float, float]
    theta0: float
    step: float
    n_rot: int


@dataclass(frozen=True)
class SearchProblem:
    """Everything both search strategies need: the grid pyramid and the quantised rotated source points."""

    cell: float
    origin: FloatArray  # target-frame position of grid cell (0, 0)'s corner
    centre: FloatArray  # rotation centre in the source frame (centroid of the search points)
    angles: FloatArray  # (n_pad,) rotations; the first n_rot are the search set
    n_rot: int
    cells_x: IntArray  # (n_pad, n_pts) grid cell of each rotated point, before translation
    cells_y: IntArray
    t_lo: IntArray  # (2,) first and last translation, in cells
    t_hi: IntArray
    ring: IntArray  # (n_pts,) radius ring of each point: rings get their own rotation dilation
    pyramid: NDArray[np.uint8]  # (levels, rings, H, W); level 0 is the likelihood grid
    schedule: IntArray  # (levels, 2): per level, log2 of the translation block and of the rotation block
    full_turn: bool = False  # the rotations cover the whole turn (rotation indices wrap around)

    @property
    def max_score(self) -> int:
        return 255 * int(self.cells_x.shape[1])


@dataclass(frozen=True)
class Separation:
    """What makes a pose another peak than the best: a source-centroid position more than `cells` grid cells
    from the best's in x or in y, or a rotation more than `rotations` steps from the best's. `floor` (of the
    best's score) is the lowest second peak searched for: below it, none is reported."""

    cells: int
    rotations: int
    floor: float


@dataclass(frozen=True)
class SearchResult:
    """Best discrete pose: source-to-target (x, y, theta), its score in [0, 1], and the nodes scored.

    second_score: with a `Separation`, the score of the best pose separated from the best (0.0 when none
    reaches the separation's floor); its ratio to `score` measures how ambiguous the optimum is (1: another
    place or heading fits as well, as along a straight wall or between repeated piers).
    """

    pose: tuple[float, float, float]
    score: float
    raw_score: int
    nodes: int
    second_score: float = 0.0


def _levels(n: int) -> int:
    return max(0, math.ceil(math.log2(max(n, 1))))


class ScoreGrids:
    """The target's likelihood grid and, built on first use and kept, its max-filtered copies: what every
    registration against this target shares.

    The likelihood covers the target's bounding box plus a zero margin on every side wide enough that every
    max-filtered copy is zero outside it (the kernel radius plus the widest filter), so a search grid anywhere in
    the target frame is exactly the overlapping block of these grids, zero elsewhere. Cells lie on the lattice of
    multiples of `cell` in the target frame. A copy is keyed by (k, r): the grid max-filtered over the window
    [c - r, c + 2^k + r - 1] in both axes (a 2^k translation block dilated by r cells of rotation motion); r is
    rounded up to 0, 1, 2, 3, 4, 6, 8, 12, ... (a looser, still admissible bound), so few copies exist.
    """

    def __init__(self, target: FloatArray, cell: float, score_radius: float, trans_levels: int) -> None:
        self.cell = cell
        self.trans_levels = trans_levels
        self.max_dilation = _round_dilation(2**trans_levels + 1)  # rho never exceeds 2^K + 1 (see build_problem)
        margin = math.ceil(score_radius / cell) + 2**trans_levels + 2 * self.max_dilation + 1
        lo = np.floor(target.min(axis=0) / cell).astype(np.int64) - margin
        hi = np.floor(target.max(axis=0) / cell).astype(np.int64) + margin
        self.first = lo  # lattice index of grid cell (0, 0)
        self.shape = (int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))
        n_copies = (trans_levels + 1) * len({_round_dilation(r) for r in range(self.max_dilation + 1)})
        if self.shape[0] * self.shape[1] * n_copies > MAX_PYRAMID_CELLS:
            raise WaterlineError(
                f"registration target grid {self.shape[0]}x{self.shape[1]} at {cell} m is too large: "
                "raise the cell or crop the target"
            )
        self.likelihood = _likelihood_grid(target, lo * cell, cell, self.shape, score_radius)
        self._filtered: dict[tuple[int, int], NDArray[np.uint8]] = {(0, 0): self.likelihood}

    @property
    def nbytes(self) -> int:
        return sum(g.nbytes for g in self._filtered.values())

    def filtered(self, k: int, r: int) -> NDArray[np.uint8]:
        """The likelihood max-filtered over [c - r, c + 2^k + r - 1] (r already rounded by `_round_dilation`)."""
        held = self._filtered.get((k, r))
        if held is not None:
            return held
        if r > self.max_dilation or k > self.trans_levels:
            raise WaterlineError(f"score grid filter (k={k}, r={r}) beyond the prepared margin")
        size = 2**k + 2 * r
        # cv2's stubs type every result as the generic MatLike; dilate keeps the uint8 of its input
        grid = cast(
            NDArray[np.uint8],
            cv2.dilate(
                self.likelihood, np.ones((size, size), np.uint8), anchor=(r, r), borderType=cv2.BORDER_CONSTANT, borderValue=0
            ),
        )
        self._filtered[(k, r)] = grid
        return grid


def _round_dilation(r: int) -> int:
    """Smallest of 0, 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^b and 3 * 2^(b-1)) that is >= r."""
    if r <= 2:
        return max(r, 0)
    b = (r - 1).bit_length() - 1  # 2^b < r <= 2^(b+1)
    return 3 << (b - 1) if r <= 3 << (b - 1) else 2 << b


def build_problem(
    source: FloatArray,
    grids: ScoreGrids,
    window: SearchWindow,
    rings: int = 4,
) -> SearchProblem:
    """The search over `window` of `source` against the prepared target `grids`: the block of the likelihood grid
    every cell `source` can reach inside the window, and its bound pyramid.

    Points are split into `rings` by distance from the centre (equal counts); each ring's grids are dilated
    only by how far its outermost point can move within a rotation block. Translations are the lattice cells
    covering the window's centre box.
    """
    cell, trans_levels = grids.cell, grids.trans_levels
    centre = source.mean(axis=0)
    rel = source - centre
    dist = np.sqrt((rel**2).sum(axis=1))
    radius = float(dist.max())
    ring = np.minimum((np.argsort(np.argsort(dist)) * rings) // len(dist), rings - 1)
    ring_radius = np.array([dist[ring == k].max(initial=0.0) for k in range(rings)])
    rot_levels = _levels(window.n_rot)
    # keep rotation blocks no wider (in point motion) than the coarsest translation block: rho <= 2^K + 1 below
    while rot_levels > 0 and radius * 2 ** (rot_levels - 1) * window.step > 2**trans_levels * cell:
        rot_levels -= 1
    n_pad = -(-window.n_rot // 2**rot_levels) * 2**rot_levels
    angles = window.theta0 + window.step * np.arange(n_pad)
    rotated = np.exp(1j * angles)[:, None] * ((rel[:, 0] + 1j * rel[:, 1]) / cell)[None, :]
    qx, qy = np.floor(rotated.real).astype(np.int64), np.floor(rotated.imag).astype(np.int64)
    q_min, q_max = np.array([qx.min(), qy.min()]), np.array([qx.max(), qy.max()])
    schedule = _schedule(trans_levels, rot_levels)
    half_turn = np.where(schedule[:, 1] > 0, 2 ** np.maximum(schedule[:, 1] - 1, 0), 0)
    # how many cells a ring's outermost point can move within half a rotation block (chord <= arc)
    rho = np.ceil(half_turn[:, None] * ring_radius[None, :] * window.step / cell * (1.0 + 1e-9)).astype(np.int64)
    rho = np.vectorize(_round_dilation, otypes=[np.int64])(rho)
    pad_lo = -q_min + rho.max() + 1
    first_t = np.floor(np.asarray(window.centre_lo) / cell).astype(np.int64)  # lattice index of the first translation
    last_t = np.ceil(np.asarray(window.centre_hi) / cell).astype(np.int64)
    first = first_t - pad_lo  # lattice index of search grid cell (0, 0)
    t_lo = pad_lo.astype(np.int64)
    t_hi = t_lo + last_t - first_t
    shape = t_hi + 2**trans_levels + q_max + rho.max() + 2
    if int(np.prod(shape)) * len(schedule) * rings > MAX_PYRAMID_CELLS:
        raise WaterlineError(
            f"registration search grid {shape[0]}x{shape[1]} at {cell} m is too large: raise the cell or narrow the window"
        )
    pyramid = np.zeros((len(schedule), rings, int(shape[0]), int(shape[1])), dtype=np.uint8)
    # the block of the prepared grids this search grid overlaps (zero outside them)
    a = first - grids.first
    src_lo, src_hi = np.maximum(a, 0), np.minimum(a + shape, grids.shape)
    if np.all(src_hi > src_lo):
        dst_lo, dst_hi = src_lo - a, src_hi - a
        for lvl in range(len(schedule)):
            for k in range(rings):
                block = grids.filtered(int(schedule[lvl, 0]), int(rho[lvl, k]))
                pyramid[lvl, k, dst_lo[0] : dst_hi[0], dst_lo[1] : dst_hi[1]] = block[
                    src_lo[0] : src_hi[0], src_lo[1] : src_hi[1]
                ]
    full_turn = window.step * window.n_rot >= 2.0 * math.pi - 1e-9
    return SearchProblem(cell, first * cell, centre, angles, window.n_rot, qx, qy, t_lo, t_hi, ring, pyramid, schedule, full_turn)


def _schedule(trans_levels: int, rot_levels: int) -> IntArray:
    """Block sizes from the leaf up: translation and rotation halve in turn, so every step has 2 or 4 children."""
    k = m = 0
    steps = [(0, 0)]
    while (k, m) != (trans_levels, rot_levels):
        if m < rot_levels and (m <= k or k == trans_levels):
            m += 1
        else:
            k += 1
        steps.append((k, m))
    return np.array(steps, dtype=np.int64)


def _likelihood_grid(
    target: FloatArray, origin: FloatArray, cell: float, shape: tuple[int, int], radius: float
) -> NDArray[np.uint8]:
    """uint8 grid of 255 * max(0, 1 - (d / radius)^2), d the distance between cell centres to the nearest target cell.

    Exact Euclidean distances within the kernel: one dilation of the occupancy by each disk of a distinct radius.
    """
    n = math.ceil(radius / cell)
    idx = np.floor((target - origin) / cell).astype(np.int64) + n
    full = (shape[0] + 2 * n, shape[1] + 2 * n)
    ok = np.all((idx >= 0) & (idx < np.asarray(full)), axis=1)
    occupied = np.zeros(full, np.uint8)
    occupied[idx[ok, 0], idx[ok, 1]] = 1
    a = np.arange(-n, n + 1)
    d2 = (a[:, None] ** 2 + a[None, :] ** 2) * cell**2
    grid = np.zeros(full, np.uint8)
    for v in np.unique(d2[d2 < radius**2]):
        weight = np.uint8(round(255.0 * (1.0 - v / radius**2)))
        np.maximum(grid, cv2.dilate(occupied, (d2 <= v).astype(np.uint8)) * weight, out=grid)
    return grid[n : n + shape[0], n : n + shape[1]].copy()


def _pose(problem: SearchProblem, rot: int, tx: int, ty: int) -> tuple[float, float, float]:
    """Source-to-target pose of the discrete pose (rotation index, translation cells)."""
    theta = float(problem.angles[rot])
    u = problem.origin + np.array([tx, ty]) * problem.cell  # where the source centre lands
    c, s = math.cos(theta), math.sin(theta)
    cx, cy = problem.centre
    return float(u[0] - (c * cx - s * cy)), float(u[1] - (s * cx + c * cy)), math.atan2(s, c)


def flat_offsets(problem: SearchProblem) -> NDArray[np.int32]:
    """(n_pad, n_pts) offset of each rotated point into one level of the pyramid (its ring's grid)."""
    _, _, h, w = problem.pyramid.shape
    flat: NDArray[np.int32] = (problem.ring * (h * w) + problem.cells_x * w + problem.cells_y).astype(np.int32)
    return flat


def _bounds(problem: SearchProblem, flat: NDArray[np.int32], nodes: IntArray) -> NDArray[np.int32]:
    """Score (level 0) or upper bound (level > 0) of each node (rows of level, rotation, tx, ty)."""
    _, rings, h, w = problem.pyramid.shape
    bounds: NDArray[np.int32] = node_bounds(
        problem.pyramid.reshape(-1), flat, np.ascontiguousarray(nodes), problem.schedule[:, 1].copy(), rings * h * w, w
    )
    return bounds


def branch_and_bound(problem: SearchProblem, batch_size: int, separation: Separation | None = None) -> SearchResult:
    """Exact maximiser of the discrete objective by best-first branch and bound, expanding nodes in batches.

    With `separation`, the search goes on for the best pose separated from the optimum (`SearchResult.
    second_score`), from the leaves and the pruned nodes of the first search: nodes whose bound is below the
    separation's floor are never expanded again, nodes wholly within the separation of the optimum not at all.
    """
    flat = flat_offsets(problem)
    steps = _child_steps(problem.schedule)
    top = len(problem.schedule) - 1
    tb, rb = (2 ** problem.schedule[top]).tolist()
    r0 = np.arange(0, problem.n_rot, rb)
    x0 = np.arange(problem.t_lo[0], problem.t_hi[0] + 1, tb)
    y0 = np.arange(problem.t_lo[1], problem.t_hi[1] + 1, tb)
    grid = np.meshgrid(np.full(1, top), r0, x0, y0, indexing="ij")
    nodes = np.column_stack([g.ravel() for g in grid]).astype(np.int64)
    bound = _bounds(problem, flat, nodes)
    floor = 0.0 if separation is None else separation.floor
    best, best_node, scored, kept = _search(problem, flat, steps, nodes, bound, batch_size, -1, None, floor)
    _, rot, tx, ty = best_node.tolist()
    second = 0
    if separation is not None and best > 0:
        low = math.ceil(separation.floor * best)
        held_nodes, held_bound = kept[:, 2:], kept[:, 0]
        far = ~_within(problem, held_nodes, best_node, separation)
        held_nodes, held_bound = held_nodes[far], held_bound[far]
        leaf = held_nodes[:, 0] == 0
        second = max(int(held_bound[leaf].max(initial=0)), low - 1)
        second, _, more, _ = _search(
            problem, flat, steps, held_nodes[~leaf], held_bound[~leaf], batch_size, second, (best_node, separation), 0.0
        )
        scored += more
        second = second if second >= low else 0
    return SearchResult(_pose(problem, rot, tx, ty), best / problem.max_score, best, scored, second / problem.max_score)


def _search(
    problem: SearchProblem,
    flat: NDArray[np.int32],
    steps: tuple[IntArray, IntArray],
    nodes: IntArray,
    bound: NDArray[np.integer],
    batch_size: int,
    best: int,
    away_from: tuple[IntArray, Separation] | None,
    keep_ratio: float,
) -> tuple[int, IntArray, int, IntArray]:
    """Best-first search from `nodes` for the best leaf scoring more than `best` (separated from `away_from`'s
    node when given): (its score, the leaf, nodes scored, the leaves and pruned nodes whose bound reached
    `keep_ratio` of the final best as rows of (bound, 0, level, rotation, tx, ty); none when `keep_ratio` is 0).
    Each step expands the `batch_size` open nodes of highest bound above the best leaf so far
    (`correlative_kernel.best_first`)."""
    _, rings, h, w = problem.pyramid.shape
    away = np.full(6, -1, np.int64)
    if away_from is not None:
        away[:] = (away_from[1].cells, away_from[1].rotations, *away_from[0].tolist())
    space = (
        problem.pyramid.reshape(-1),
        flat,
        problem.schedule,
        rings * h * w,
        w,
        *steps,
        problem.n_rot,
        problem.t_hi,
        problem.full_turn,
    )
    found, leaf, scored, kept = best_first(
        space,
        np.ascontiguousarray(nodes, dtype=np.int64),
        np.asarray(bound, dtype=np.int64),
        batch_size,
        best,
        np.array([0, 0, problem.t_lo[0], problem.t_lo[1]], np.int64),
        away,
        keep_ratio,
    )
    return int(found), leaf, int(scored), kept


def _within(problem: SearchProblem, nodes: IntArray, centre: IntArray, separation: Separation) -> NDArray[np.bool_]:
    """Whether every pose of each node (block of rotations x translations) lies within `separation` of `centre`."""
    away = np.array([separation.cells, separation.rotations, *centre.tolist()], np.int64)
    inside: NDArray[np.bool_] = nodes_within(
        problem.schedule, problem.n_rot, problem.full_turn, away, np.ascontiguousarray(nodes)
    )
    return inside


def _child_steps(schedule: IntArray) -> tuple[IntArray, IntArray]:
    """Per level, the (level, rotation, tx, ty) offsets from a node to its children one level down (rotation halves
    and/or translation quarters), as a (levels, 8, 4) table and the count of each level's (level 0, the leaves,
    has none)."""
    table = np.zeros((len(schedule), 8, 4), np.int64)
    counts = np.zeros(len(schedule), np.int64)
    for lvl in range(1, len(schedule)):
        split_trans, split_rot = (schedule[lvl] > schedule[lvl - 1]).tolist()
        t_half, r_half = 1 << int(schedule[lvl - 1, 0]), 1 << int(schedule[lvl - 1, 1])
        steps = [
            (-1, dr * r_half, dx * t_half, dy * t_half)
            for dr in ((0, 1) if split_rot else (0,))
            for dx, dy in (((0, 0), (0, 1), (1, 0), (1, 1)) if split_trans else ((0, 0),))
        ]
        table[lvl, : len(steps)] = steps
        counts[lvl] = len(steps)
    return table, counts


def score_map(problem: SearchProblem, rot: int) -> NDArray[np.float64]:
    """Raw score of every translation of rotation `rot` (translations t_lo..t_hi in cells), one FFT correlation."""
    grid = problem.pyramid[0, 0].astype(np.float64)
    nx, ny = (problem.t_hi - problem.t_lo + 1).tolist()
    q = np.column_stack((problem.cells_x[rot], problem.cells_y[rot]))
    qmin = q.min(axis=0)
    span = q.max(axis=0) - qmin + 1
    counts = np.zeros(span)
    np.add.at(counts, (q[:, 0] - qmin[0], q[:, 1] - qmin[1]), 1.0)
    x0, y0 = problem.t_lo + qmin
    window = grid[x0 : x0 + nx + span[0] - 1, y0 : y0 + ny + span[1] - 1]
    scores: NDArray[np.float64] = np.rint(signal.correlate(window, counts, mode="valid", method="fft"))
    return scores


def exhaustive_search(problem: SearchProblem, separation: Separation | None = None) -> SearchResult:
    """Reference: score every (rotation, translation) of the same discrete set (`score_map` per rotation); with
    `separation`, also the best pose separated from the optimum, as `branch_and_bound` reports it."""
    nx, ny = (problem.t_hi - problem.t_lo + 1).tolist()
    scores = np.stack([score_map(problem, rot) for rot in range(problem.n_rot)])
    rot, ix, iy = (int(v) for v in np.unravel_index(int(np.argmax(scores)), scores.shape))
    best = int(scores[rot, ix, iy])
    second = 0
    if separation is not None and best > 0:
        c, r = separation.cells, separation.rotations
        d_rot = np.arange(problem.n_rot) - rot
        if problem.full_turn:
            d_rot = (d_rot + problem.n_rot // 2) % problem.n_rot - problem.n_rot // 2
        near = np.abs(d_rot)[:, None, None] <= r
        near = near & (np.abs(np.arange(nx) - ix) <= c)[None, :, None] & (np.abs(np.arange(ny) - iy) <= c)[None, None, :]
        second = int(scores[~near].max(initial=0))
        second = second if second >= math.ceil(separation.floor * best) else 0
    node = (rot, int(problem.t_lo[0] + ix), int(problem.t_lo[1] + iy))
    return SearchResult(
        _pose(problem, *node), best / problem.max_score, best, problem.n_rot * nx * ny, second / problem.max_score
    )
