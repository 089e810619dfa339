"""Place descriptors for candidate search: range histograms of 2-D keyframe clouds and a KD-tree over them."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from protocol.errors import WaterlineError
from protocol.geometry import FloatArray


def range_histogram(points: FloatArray, n_bins: int, r_max: float) -> FloatArray:
    """Histogram of point ranges from the keyframe origin (clipped to r_max), divided by its largest count.

    An empty cloud gives all zeros.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(n_bins)
    r = np.minimum(np.hypot(pts[:, 0], pts[:, 1]), r_max)
    counts, _ = np.histogram(r, bins=n_bins, range=(0.0, r_max))
    normalised: FloatArray = counts / counts.max()
    return normalised


class CandidateIndex:
    """Nearest USV keyframes by descriptor distance.

    Keyframes are added one at a time; the KD-tree is rebuilt lazily, and keyframes added since the last
    rebuild are searched by brute force until they exceed a quarter of the tree (amortised O(log n) insert).
    """

    def __init__(self, n_bins: int) -> None:
        self.n_bins = n_bins
        self._ids: list[int] = []
        self._descriptors: list[FloatArray] = []
        self._tree: cKDTree | None = None
        self._n_tree = 0

    def __len__(self) -> int:
        return len(self._ids)

    def add(self, keyframe_id: int, descriptor: FloatArray) -> None:
        """Index the descriptor of one USV keyframe."""
        d = np.asarray(descriptor, dtype=np.float64)
        if d.shape != (self.n_bins,) or not np.all(np.isfinite(d)):
            raise WaterlineError(f"descriptor of keyframe {keyframe_id}: want {self.n_bins} finite values, got shape {d.shape}")
        self._ids.append(int(keyframe_id))
        self._descriptors.append(d)

    def _refresh(self) -> None:
        pending = len(self._ids) - self._n_tree
        if pending > max(32, self._n_tree // 4):
            self._tree = cKDTree(np.asarray(self._descriptors))
            self._n_tree = len(self._ids)

    def query(self, descriptor: FloatArray, k: int = 5, max_distance: float | None = None) -> list[tuple[int, float]]:
        """Up to k (usv_keyframe_id, distance) pairs, nearest first, optionally only those within max_distance."""
        if not self._ids:
            return []
        self._refresh()
        q = np.asarray(descriptor, dtype=np.float64)
        bound = np.inf if max_distance is None else max_distance
        rows: list[NDArray[np.intp]] = []
        dists: list[FloatArray] = []
        if self._tree is not None:
            d, i = self._tree.query(q, k=min(k, self._n_tree), distance_upper_bound=bound)
            d, i = np.atleast_1d(d), np.atleast_1d(i)
            ok = np.isfinite(d)
            rows.append(i[ok])
            dists.append(d[ok])
        if len(self._ids) > self._n_tree:
            recent = np.asarray(self._descriptors[self._n_tree :])
            d = np.linalg.norm(recent - q, axis=1)
            ok = d <= bound
            rows.append(np.flatnonzero(ok) + self._n_tree)
            dists.append(d[ok])
        row = np.concatenate(rows).astype(np.int64)
        dist = np.concatenate(dists)
        order = np.argsort(dist, kind="stable")[:k]
        return [(self._ids[r], float(dist_)) for r, dist_ in zip(row[order], dist[order])]
