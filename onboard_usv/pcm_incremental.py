"""Incremental PCM of one robot pair: each new closure costs one row of the consistency matrix.

The kept set is a maximum clique of the pairwise-consistency graph, as in ``pcm_select``, maintained as closures
arrive. If a new closure is consistent with every closure of the current maximum clique C, C plus it is a maximum
clique of the grown graph. Otherwise the grown graph's maximum clique is C itself unless some clique of |C| closures
lies among the new closure's consistent neighbours, so the search runs on that neighbourhood only (small for an
outlier) and stops at the first such clique. Accepted closures stay accepted unless a strictly larger clique
replaces them. The odometry chains may only grow by appended keyframes between calls; any other change re-solves
the whole pair exactly with ``pcm_select``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from onboard_usv.closure import Closure
from onboard_usv.graph_config import PcmConfig
from onboard_usv.lie_batch import LieGroup, lie_group_of
from onboard_usv.max_clique import clique_of_size
from onboard_usv.pcm import (
    GraphError,
    OdometryChain,
    _normalised,
    _odometry_distances,
    _Offsets,
    _offsets,
    _pair_distances,
    pcm_bounds,
    pcm_select,
)

_FIELDS = tuple(_Offsets.__dataclass_fields__)


@dataclass(frozen=True)
class PcmUpdate:
    """What one ``IncrementalPcm.add`` / ``extend`` changed (indices in arrival order of the pair's closures)."""

    kept_indices: tuple[int, ...]
    added: tuple[int, ...]
    removed: tuple[int, ...]
    resolved: bool  # a clique search (neighbourhood or whole pair) ran
    searched: int  # closures in the graph the clique search ran on (0 when none ran)
    consistency_ms: float
    clique_ms: float

    @property
    def changed(self) -> bool:
        """Whether the kept set changed, i.e. whether the graph's closure factors need replacing."""
        return bool(self.added or self.removed)


def _grown(a: np.ndarray, n: int, axes: int) -> np.ndarray:
    """``a`` with room for at least ``n`` entries on its first ``axes`` axes (capacity doubling)."""
    if a.shape[0] >= n:
        return a
    cap = max(n, 2 * a.shape[0])
    out = np.zeros((cap,) * axes + a.shape[axes:], dtype=a.dtype)
    out[tuple(slice(0, m) for m in a.shape[:axes])] = a
    return out


class IncrementalPcm:
    """PCM of the closures between ``robot_a`` and ``robot_b`` (the same name for intra-robot closures), grown
    one closure at a time. Closures are stored as given; ``kept_indices`` refer to their arrival order."""

    def __init__(self, robot_a: str, robot_b: str, cfg: PcmConfig) -> None:
        # closures are held oriented from the alphabetically first robot, as pcm_select orients each pair
        self.robot_a, self.robot_b = sorted((robot_a, robot_b))
        self.cfg = cfg
        self._closures: list[Closure] = []
        self._group: LieGroup | None = None
        self._store: dict[str, np.ndarray] = {}
        self._consistency = np.zeros((0, 0), dtype=bool)
        self._active = np.zeros(0, dtype=bool)  # passed the odometry check (always, for inter-robot pairs)
        self._clique: list[int] = []  # a maximum clique of the active closures, whatever its size
        self._chains: dict[str, OdometryChain] = {}

    def __len__(self) -> int:
        return len(self._closures)

    @property
    def closures(self) -> tuple[Closure, ...]:
        return tuple(self._closures)

    @property
    def kept_indices(self) -> tuple[int, ...]:
        """The kept closures: the maximum clique, or nothing while it is smaller than ``min_clique_size``."""
        if not self.cfg.enabled:
            return tuple(range(len(self._closures)))
        return tuple(self._clique) if len(self._clique) >= self.cfg.min_clique_size else ()

    @property
    def consistency(self) -> np.ndarray:
        """(n, n) bool pairwise consistency of the closures so far (False for odometry-rejected ones)."""
        n = len(self._closures)
        return self._consistency[:n, :n].copy()

    @property
    def odometry_rejected(self) -> tuple[int, ...]:
        return tuple(np.flatnonzero(~self._active[: len(self._closures)]).tolist())

    def extend(self, closures: Sequence[Closure], chains: Mapping[str, OdometryChain]) -> PcmUpdate:
        """Add several closures; the update reports the net change of the kept set over all of them."""
        before = set(self.kept_indices)
        resolved, searched, cons_ms, clique_ms = False, 0, 0.0, 0.0
        for c in closures:
            u = self.add(c, chains)
            resolved, searched = resolved or u.resolved, searched + u.searched
            cons_ms, clique_ms = cons_ms + u.consistency_ms, clique_ms + u.clique_ms
        return self._update(before, resolved, searched, cons_ms, clique_ms)

    def add(self, closure: Closure, chains: Mapping[str, OdometryChain]) -> PcmUpdate:
        """Add one closure (either robot order) with the robots' current odometry chains."""
        t0 = time.perf_counter()
        if {closure.robot_a, closure.robot_b} != {self.robot_a, self.robot_b}:
            raise GraphError(f"closure {closure.robot_a}->{closure.robot_b} given to PCM of {self.robot_a}->{self.robot_b}")
        group = lie_group_of(closure.pose)
        if self._group is None:
            self._group = group
        elif group is not self._group:
            raise GraphError("all closures of a robot pair must share one pose type")
        chain_a, chain_b = self._chain(chains, self.robot_a), self._chain(chains, self.robot_b)
        before = set(self.kept_indices)
        c = _normalised(closure, group, self.robot_a)
        off = _offsets(group, [c], chain_a, chain_b)  # validates the keys before anything is stored
        if not self.cfg.enabled:
            self._closures.append(closure)
            return self._update(before, False, 0, 0.0, 0.0)
        if not self._chains_extend(chain_a, chain_b):
            self._closures.append(closure)
            return self._resolve_all(before, chains, t0)
        idx = len(self._closures)
        self._closures.append(closure)
        self._append(off, idx)
        active = not (self.robot_a == self.robot_b and self.cfg.odometry_check) or bool(
            _odometry_distances(group, off, chain_a)[0] < pcm_bounds(self.cfg, group.dim)[1]
        )
        self._active[idx] = active
        old = np.flatnonzero(self._active[:idx])
        if active and len(old):
            view = _Offsets(*(self._store[f][: idx + 1] for f in _FIELDS))
            d = _pair_distances(group, view, chain_a, chain_b, old, np.full(len(old), idx))
            ok = d < pcm_bounds(self.cfg, group.dim)[0]
            self._consistency[old, idx] = self._consistency[idx, old] = ok
        t1 = time.perf_counter()
        searched = self._grow_clique(idx) if active else 0
        t2 = time.perf_counter()
        return self._update(before, searched > 0, searched, (t1 - t0) * 1e3, (t2 - t1) * 1e3)

    # ------------------------------------------------------------------------------------------- internals
    def _chain(self, chains: Mapping[str, OdometryChain], robot: str) -> OdometryChain:
        if robot not in chains:
            raise GraphError(f"no odometry chain for robot {robot!r}")
        return chains[robot]

    def _chains_extend(self, chain_a: OdometryChain, chain_b: OdometryChain) -> bool:
        """Record the chains; False when one is not the previous one with keyframes appended."""
        ok = True
        for robot, chain in ((self.robot_a, chain_a), (self.robot_b, chain_b)):
            prev = self._chains.get(robot)
            if prev is not None and prev is not chain:
                m = len(prev.keys)
                ok = (
                    ok
                    and len(chain.keys) >= m
                    and chain.scale_sigma == prev.scale_sigma
                    and all(np.array_equal(getattr(chain, f)[:m], getattr(prev, f)) for f in ("keys", "poses", "cumulative"))
                )
            self._chains[robot] = chain
        return ok

    def _append(self, off: _Offsets, idx: int) -> None:
        for f in _FIELDS:
            row = getattr(off, f)
            store = self._store.get(f, np.zeros((0,) + row.shape[1:], dtype=row.dtype))
            self._store[f] = store = _grown(store, idx + 1, 1)
            store[idx] = row[0]
        self._consistency = _grown(self._consistency, idx + 1, 2)
        self._active = _grown(self._active, idx + 1, 1)

    def _grow_clique(self, idx: int) -> int:
        """Update the maximum clique for active closure ``idx``; the size of the graph searched (0 if none)."""
        clique = self._clique
        row = self._consistency[idx]
        if not clique or row[clique].all():
            clique.append(idx)
            return 0
        nbr = np.flatnonzero(row[:idx])
        if len(nbr) < len(clique):
            return 0  # too few consistent neighbours for a larger clique: no search
        found = clique_of_size(self._consistency[np.ix_(nbr, nbr)], len(clique))
        if found is not None:
            self._clique = [*nbr[found].tolist(), idx]
        return len(nbr)

    def _resolve_all(self, before: set[int], chains: Mapping[str, OdometryChain], t0: float) -> PcmUpdate:
        """Exact PCM of every closure so far after an odometry chain changed other than by appending."""
        assert self._group is not None
        n = len(self._closures)
        res = pcm_select(self._closures, chains, self.cfg.model_copy(update={"min_clique_size": 1}))
        normalised = [_normalised(c, self._group, self.robot_a) for c in self._closures]
        off = _offsets(self._group, normalised, chains[self.robot_a], chains[self.robot_b])
        self._store = {f: getattr(off, f).copy() for f in _FIELDS}
        self._consistency = res.consistency.copy()
        self._active = np.ones(n, dtype=bool)
        self._active[list(res.odometry_rejected)] = False
        self._clique = list(res.kept_indices)
        return self._update(
            before, True, n, res.timings.consistency_ms, (time.perf_counter() - t0) * 1e3 - res.timings.consistency_ms
        )

    def _update(self, before: set[int], resolved: bool, searched: int, cons_ms: float, clique_ms: float) -> PcmUpdate:
        kept = self.kept_indices
        now = set(kept)
        return PcmUpdate(kept, tuple(sorted(now - before)), tuple(sorted(before - now)), resolved, searched, cons_ms, clique_ms)
