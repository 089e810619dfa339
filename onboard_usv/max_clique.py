"""Exact maximum clique: branch and bound with a greedy-colouring bound (Tomita's MCQ), on Python-int bitsets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class _Frame:
    """One search frame: candidates in greedy-colour order with their colours, the next index, the candidate set."""

    vertices: list[int]
    colours: list[int]
    k: int
    candidates: int


def _row_bitsets(adjacency: np.ndarray) -> list[int]:
    packed = np.packbits(adjacency, axis=1, bitorder="little")
    return [int.from_bytes(row.tobytes(), "little") for row in packed]


def maximum_clique(adjacency: np.ndarray) -> list[int]:
    """Indices (ascending) of one maximum clique of the undirected graph ``adjacency`` (n x n, bool, symmetric).

    The diagonal is ignored. Vertices are explored in non-increasing degree order and every branch is bounded by
    the number of colours of a greedy colouring of its candidate set, so dense inlier cliques among sparse
    outliers are found after very few nodes. Ties go to the clique found first in that order (deterministic).
    """
    n = len(adjacency)
    return _search(adjacency, 2, n) or list(range(min(n, 1)))


def clique_of_size(adjacency: np.ndarray, size: int) -> list[int] | None:
    """Indices (ascending) of the first clique of at least ``size`` (>= 1) vertices found, or None if none exists.

    The same search as ``maximum_clique`` with every branch that cannot reach ``size`` cut from the start, and
    stopped at the first hit: when no clique can exceed ``size`` (the caller knows a bound), the hit is maximum.
    """
    return _search(adjacency, size, size)


def _search(adjacency: np.ndarray, at_least: int, stop_at: int) -> list[int] | None:
    """Branch and bound for the largest clique of at least ``at_least`` vertices, stopping at ``stop_at``."""
    adj = np.asarray(adjacency, dtype=bool)
    n = len(adj)
    if n < at_least:
        return None
    adj = adj & ~np.eye(n, dtype=bool)
    order = np.argsort(-adj.sum(axis=1), kind="stable")
    nbr = _row_bitsets(adj[np.ix_(order, order)])
    best: list[int] = []
    bound = at_least - 1  # a branch must beat this size to be explored
    clique: list[int] = []

    def coloured(candidates: int) -> _Frame:
        """The search frame of a candidate set (greedy colouring in vertex order)."""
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
        return _Frame(vertices, colours, len(vertices) - 1, candidates)

    # depth-first with an explicit stack (a clique can be thousands of closures deep on a long mission)
    stack = [coloured((1 << n) - 1)]
    while stack:
        frame = stack[-1]
        vertices, colours, k, candidates = frame.vertices, frame.colours, frame.k, frame.candidates
        if k < 0 or len(clique) + colours[k] <= bound:
            stack.pop()  # this branch is exhausted or bounded: back to the parent's next vertex
            if stack:
                parent = stack[-1]
                parent.candidates &= ~(1 << clique.pop())
                parent.k -= 1
            continue
        v = vertices[k]
        clique.append(v)
        rest = candidates & nbr[v]
        if rest:
            stack.append(coloured(rest))
            continue
        if len(clique) > bound:
            best, bound = clique.copy(), len(clique)
            if bound >= stop_at:
                break
        clique.pop()
        frame.candidates = candidates & ~(1 << v)
        frame.k = k - 1
    return sorted(int(order[v]) for v in best) if best else None
