"""Exact maximum clique: branch and bound with a greedy-colouring bound (Tomita's MCQ), on Python-int bitsets."""

from __future__ import annotations

import numpy as np


def _row_bitsets(adjacency: np.ndarray) -> list[int]:
    packed = np.packbits(adjacency, axis=1, bitorder="little")
    return [int.from_bytes(row.tobytes(), "little") for row in packed]


def maximum_clique(adjacency: np.ndarray) -> list[int]:
    """Indices (ascending) of one maximum clique of the undirected graph ``adjacency`` (n x n, bool, symmetric).

    The diagonal is ignored. Vertices are explored in non-increasing degree order and every branch is bounded by
    the number of colours of a greedy colouring of its candidate set, so dense inlier cliques among sparse
    outliers are found after very few nodes. Ties go to the clique found first in that order (deterministic).
    """
    adj = np.asarray(adjacency, dtype=bool)
    n = len(adj)
    if n == 0:
        return []
    adj = adj & ~np.eye(n, dtype=bool)
    order = np.argsort(-adj.sum(axis=1), kind="stable")
    nbr = _row_bitsets(adj[np.ix_(order, order)])
    best: list[int] = [0]
    clique: list[int] = []

    def expand(candidates: int) -> None:
        nonlocal best
        vertices: list[int] = []
        colours: list[int] = []
        uncoloured, colour = candidates, 0
        while uncoloured:
            colour += 1
            free = uncoloured
            while free:
                low = free & -free
                v = low.bit_length() - 1
                free = (free ^ low) & ~nbr[v]
                uncoloured ^= low
                vertices.append(v)
                colours.append(colour)
        for k in range(len(vertices) - 1, -1, -1):
            if len(clique) + colours[k] <= len(best):
                return
            v = vertices[k]
            clique.append(v)
            rest = candidates & nbr[v]
            if rest:
                expand(rest)
            elif len(clique) > len(best):
                best = clique.copy()
            clique.pop()
            candidates &= ~(1 << v)

    expand((1 << n) - 1)
    return sorted(int(order[v]) for v in best)
