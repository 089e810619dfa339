"""Which places a new place may close a loop with: range-histogram descriptors (a KD-tree per robot, and one
over the target robot's places), and, once a source robot's frame is joined to the target's, the target
places near its estimate. For a robot's loops with itself only the estimate proposes, skipping its recent
window. Sonar submaps too small to match are never proposed, as source or (between AUVs, within one) as target.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from onboard_usv.config import UsvConfig
from onboard_usv.descriptors import CandidateIndex, range_histogram
from onboard_usv.graph import MergedGraph
from onboard_usv.submaps import Submap
from protocol.geometry import FloatArray, Pose2

SubmapOf = Callable[[str, int], Submap]


@dataclass(frozen=True, slots=True)
class Place:
    """A keyframe whose submap a closure can register: robot (or AUV segment), keyframe index, stamp (s), and the
    compass yaw (rad, ENU) of its submap's frame when known (an AUV's own frame is north-aligned, so its own yaw).
    Its closures attach to keyframe ``anchor`` of the submap's window (None: this one), where the submap's frame
    sits at ``anchor_offset`` (``submaps.closure_anchor``)."""

    robot: str
    index: int
    stamp: float
    heading: float | None
    anchor: int | None = None
    anchor_offset: Pose2 = (0.0, 0.0, 0.0)

    @property
    def anchor_index(self) -> int:
        """The keyframe index its closures attach to."""
        return self.index if self.anchor is None else self.anchor


class CandidateProposer:
    """Candidate pairs (source position, target position, descriptor distance; 0 for proposals by the
    estimate) for each new place; ``places`` is the loop closer's, per robot in arrival order."""

    def __init__(
        self,
        target_robot: str,
        cfg: UsvConfig,
        graph: MergedGraph,
        places: dict[str, list[Place]],
        submap_of: SubmapOf,
        *,
        use_descriptors: bool,
        exclude_window: int,
        sonar_target: bool,
    ) -> None:
        self.target_robot = target_robot
        self.cfg = cfg
        self.graph = graph
        self.places = places
        self.submap_of = submap_of
        self.use_descriptors = use_descriptors
        self.exclude_window = exclude_window  # self-closures: target places this close in the chain are skipped
        self.sonar_target = sonar_target  # the target's submaps are sonar submaps: too small ones are skipped
        self._target_index = CandidateIndex(cfg.candidates.n_bins)
        self.index: dict[str, CandidateIndex] = {}  # per source robot

    def add_robot(self, robot: str) -> None:
        if robot != self.target_robot:
            self.index[robot] = CandidateIndex(self.cfg.candidates.n_bins)

    def _descriptor(self, submap: FloatArray) -> FloatArray:
        return range_histogram(submap, self.cfg.candidates.n_bins, self.cfg.candidates.r_max_m)

    def _query(self, index: CandidateIndex, desc: FloatArray) -> list[tuple[int, float]]:
        return index.query(desc, self.cfg.candidates.k, self.cfg.candidates.max_distance)

    def for_target(self, pos: int) -> dict[str, list[tuple[int, int, float]]]:
        """The new target place ``pos`` against every source robot's places, by descriptor."""
        if not self.use_descriptors:
            return {}
        submap = self.submap_of(self.target_robot, pos).points
        if self.sonar_target and len(submap) < self.cfg.candidates.min_sonar_points:
            return {}
        desc = self._descriptor(submap)
        self._target_index.add(pos, desc)
        return {robot: [(p, pos, d) for p, d in self._query(index, desc)] for robot, index in self.index.items() if len(index)}

    def for_source(self, place: Place, pos: int) -> list[tuple[int, int, float]]:
        """The new place ``pos`` of a source robot against the target's places."""
        submap = self.submap_of(place.robot, pos).points
        if len(submap) < self.cfg.candidates.min_sonar_points:
            return []  # too little structure to tell places apart
        hits: list[tuple[int, float]] = []
        if self.use_descriptors and len(self._target_index):
            desc = self._descriptor(submap)
            self.index[place.robot].add(pos, desc)
            hits = self._query(self._target_index, desc)
        hits += [(t, 0.0) for t in self._nearby(place, pos)]
        return [(pos, t, d) for t, d in hits]

    def _nearby(self, place: Place, pos: int) -> list[int]:
        """Once the source and target frames are joined: target places within ``merged_radius`` of the place's
        estimate, nearest first (up to k). Sonar submaps too small to match, and for self-closures the places of
        the recent window, are skipped."""
        if not self.graph.same_frame(place.robot, self.target_robot):
            return []
        a = self.graph.pose(place.robot, place.index)
        targets = self.places[self.target_robot]
        own = place.robot == self.target_robot
        cands = list(range(max(0, pos - self.exclude_window) if own else len(targets)))
        if a is None or not cands:
            return []
        xy = self.graph.positions(self.target_robot, [targets[t].index for t in cands])
        d = np.hypot(xy[:, 0] - a[0], xy[:, 1] - a[1])
        near: list[int] = []
        for o in np.argsort(d, kind="stable"):  # nearest first; a submap is built only for a place in reach
            if len(near) == self.cfg.candidates.k or d[o] > self.cfg.candidates.merged_radius_m:
                break
            t = cands[int(o)]
            if not self.sonar_target or len(self.submap_of(self.target_robot, t).points) >= self.cfg.candidates.min_sonar_points:
                near.append(t)
        return near
