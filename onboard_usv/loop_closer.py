"""Loop closure between a target robot's places and source robots' places, into one merged graph.

candidates (range-histogram descriptors, and places near the current estimate once the two frames are joined)
-> a scheduler that spends at most ``registration.budget_ms_per_s`` of registration per second of mission, best
candidates first, one budget for all the closers of a USV (onboard_usv.scheduler) -> registration (global
without a guess, within the compass window when both headings are known; around the estimate once joined; each
target's score grids built once and cached) -> gates (the registration's own, then the compass heading) -> PCM
per robot pair -> the graph's closures, once a source robot's rest on enough independent source submaps
(``pcm.min_independent_submaps``) and outweigh any rival frame offset (``pcm.rival_ratio``). The USV runs it with its LiDAR
keyframes as targets and the AUV segments as sources, with each AUV segment as target and the later ones as sources
(sonar to sonar between AUVs), and with each robot as both (its revisits: an AUV segment's, and the USV's own
LiDAR to LiDAR); the single-robot sonar SLAM baseline runs the last with one AUV (closures of a robot with itself,
proposed by the estimate only).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import gtsam
import numpy as np

from onboard_usv.candidates import CandidateProposer, Place, SubmapOf
from onboard_usv.closure import Closure
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.graph_config import PcmConfig
from onboard_usv.pcm import pcm_select, rival_clique
from onboard_usv.pcm_incremental import IncrementalPcm
from onboard_usv.registration import TargetCache, compass_window, register
from onboard_usv.scheduler import Candidate, RegistrationBudget, RegistrationScheduler
from protocol.geometry import FloatArray, Pose2, se2_between, wrap_angle
from protocol.timings import Timings


@dataclass(frozen=True, slots=True)
class Attempt:
    """One registration tried: the source place's pose in the target place's frame, its quality (as
    `RegistrationResult` measures it), and whether it passed the gates (then PCM decides whether it is kept)."""

    source: Place
    target: Place
    pose: Pose2
    overlap: float
    rmse: float
    score: float
    ambiguity: float
    conditioning: float
    target_overlap: float
    gate: bool
    guided: bool


@dataclass(slots=True)
class CloserStats:
    candidates: int = 0
    registrations: int = 0
    gate_passed: int = 0
    compass_window: int = 0  # global searches restricted to the compasses' rotation window
    full_turn: int = 0  # global searches over the full turn (no heading for one of the places)


class LoopCloser:
    """``add_target`` / ``add_source`` per new place; each returns whether the graph's closures changed."""

    def __init__(
        self,
        target_robot: str,
        cfg: UsvConfig,
        graph: MergedGraph,
        submap_of: SubmapOf,
        timings: Timings,
        *,
        use_descriptors: bool = True,
        exclude_window: int = 0,
        sonar_target: bool = False,
        budget: RegistrationBudget | None = None,
    ) -> None:
        self.target_robot = target_robot
        self.cfg = cfg
        self.graph = graph
        self.submap_of = submap_of
        self.timings = timings
        self.places: dict[str, list[Place]] = {target_robot: []}
        self.candidates = CandidateProposer(
            target_robot,
            cfg,
            graph,
            self.places,
            submap_of,
            use_descriptors=use_descriptors,
            exclude_window=exclude_window,
            sonar_target=sonar_target,
        )
        self.attempts: list[Attempt] = []
        self.gated: dict[str, list[Attempt]] = {}  # per source robot: attempts that passed the gates
        self.closures: dict[str, list[Closure]] = {}  # ... and their closures (target place -> source place)
        self.kept: dict[str, list[Attempt]] = {}
        self.pcm: dict[str, IncrementalPcm] = {}  # per source robot: grows the consistent set closure by closure
        self.stats = CloserStats()
        self.scheduler = RegistrationScheduler(cfg.registration, budget)
        self.targets = TargetCache(cfg.registration)
        self._now_s = -float("inf")

    @classmethod
    def revisits(
        cls,
        robot: str,
        cfg: UsvConfig,
        graph: MergedGraph,
        submap_of: SubmapOf,
        timings: Timings,
        *,
        sonar: bool = True,
        budget: RegistrationBudget | None = None,
    ) -> LoopCloser:
        """Closures of one robot with itself (an AUV segment's sonar submaps, or with ``sonar`` False the USV's LiDAR
        ones): places near its estimate, more than ``submaps.sonar_window`` keyframes back."""
        closer = cls(
            robot,
            cfg,
            graph,
            submap_of,
            timings,
            use_descriptors=False,
            exclude_window=cfg.submaps.sonar_window + 1,
            sonar_target=sonar,
            budget=budget,
        )
        closer.add_robot(robot)
        return closer

    @classmethod
    def between_auvs(
        cls,
        target: str,
        cfg: UsvConfig,
        graph: MergedGraph,
        submap_of: SubmapOf,
        timings: Timings,
        *,
        budget: RegistrationBudget | None = None,
    ) -> LoopCloser:
        """Sonar-to-sonar closures of other AUV segments (``add_robot`` each) with the AUV segment ``target``: proposed
        by descriptors, and by the estimate once both are in one frame."""
        return cls(target, cfg, graph, submap_of, timings, sonar_target=True, budget=budget)

    def add_robot(self, robot: str) -> None:
        """A source robot (or AUV segment; or the target robot itself, for self-closures): its closures and index."""
        self.places.setdefault(robot, [])
        self.candidates.add_robot(robot)
        self.gated.setdefault(robot, [])
        self.closures.setdefault(robot, [])
        self.kept.setdefault(robot, [])
        self.pcm.setdefault(robot, IncrementalPcm(self.target_robot, robot, self.cfg.pcm))

    def add_target(self, place: Place, now_s: float) -> bool:
        """A new place of the target robot (its submap is ``submap_of(target_robot, pos)``), matched against every
        source robot's places."""
        self.places[self.target_robot].append(place)
        for robot, pairs in self.candidates.for_target(len(self.places[self.target_robot]) - 1).items():
            self._offer(robot, pairs, now_s)
        return self.run_due(now_s)

    def add_source(self, place: Place, now_s: float) -> bool:
        """A new place of a source robot (a place of the target robot itself is both: self-closures)."""
        places = self.places[place.robot]
        places.append(place)
        with self.timings.time("candidates"):
            pairs = self.candidates.for_source(place, len(places) - 1)
        self._offer(place.robot, pairs, now_s)
        return self.run_due(now_s)

    def _offer(self, robot: str, pairs: list[tuple[int, int, float]], now_s: float) -> None:
        """Candidate pairs (source position, target position, descriptor distance) to the scheduler."""
        self._now_s = max(self._now_s, now_s)  # arrival times of two sources may interleave slightly
        for spos, tpos, dist in pairs:
            self.stats.candidates += 1
            self.scheduler.offer(Candidate(robot, spos, tpos, 0, 0, dist), self._now_s)

    def run_due(self, now_s: float) -> bool:
        """Register what the budget releases now; PCM for each robot that gained a gated closure. Returns whether
        the graph's closures changed."""
        self._now_s = max(self._now_s, now_s)
        gained: dict[str, int] = {}
        for c in self.scheduler.due(self._now_s):
            if self._register(c):
                gained[c.robot] = gained.get(c.robot, 0) + 1
        return any([self._select(robot, n) for robot, n in sorted(gained.items())])

    def _register(self, c: Candidate) -> bool:
        """Register one released candidate (both submaps are fixed once built: version 0); True if it passed the gates."""
        robot, spos, tpos = c.robot, c.auv_index, c.usv_index
        src, tgt = self.places[robot][spos], self.places[self.target_robot][tpos]
        guess = self._guess(src, tgt)
        rc = self.cfg.registration
        window = None if guess is not None or src.heading is None else compass_window(src.heading, tgt.heading, rc)
        target = self.targets.get(tpos, self.submap_of(self.target_robot, tpos))
        res = register(self.submap_of(robot, spos), target, rc, initial_guess=guess, rotation_window=window)
        self.scheduler.charge(c, res)
        self.stats.registrations += 1
        if guess is None:
            if res.rotation_window:
                self.stats.compass_window += 1
            else:
                self.stats.full_turn += 1
        self.timings.add("registration_global", res.timings.get("global_ms", 0.0))
        self.timings.add("registration_refine", res.timings.get("refine_ms", 0.0))
        gate = res.success and self._heading_agrees(src, tgt, res.pose[2])
        att = Attempt(
            src,
            tgt,
            res.pose,
            res.overlap,
            res.rmse,
            res.score,
            res.ambiguity,
            res.conditioning,
            res.target_overlap,
            gate,
            guess is not None,
        )
        self.attempts.append(att)
        if gate:
            self.stats.gate_passed += 1
            self.gated[robot].append(att)
            # numpy's stubs widen inv's result to floating[Any]; a float64 matrix inverts to float64
            cov = cast(FloatArray, np.linalg.inv(res.information + 1e-9 * np.eye(3)))
            self.closures[robot].append(anchored(src, tgt, res.pose, cov + np.diag(np.square(rc.accuracy_sigmas))))
        return gate

    def _heading_agrees(self, src: Place, tgt: Place, theta: float) -> bool:
        """Whether a closure's rotation matches the two compasses (each place's submap frame has a known yaw)."""
        gate = self.cfg.registration.heading_window_deg
        if gate is None or src.heading is None or tgt.heading is None:
            return True
        return abs(float(wrap_angle(theta - (src.heading - tgt.heading)))) <= math.radians(gate)

    def _guess(self, src: Place, tgt: Place) -> Pose2 | None:
        """The source place in the target place's frame from the current estimate, once their frames are joined."""
        if not self.graph.same_frame(src.robot, tgt.robot):
            return None
        a, t = self.graph.pose(src.robot, src.index), self.graph.pose(tgt.robot, tgt.index)
        return None if a is None or t is None else se2_between(t, a)

    def _select(self, robot: str, new: int) -> bool:
        """PCM over this robot's gated closures, the ``new`` latest added: incrementally (``pcm.incremental``), or
        the exact maximum clique over all of them. A source robot's clique joins the frames only on enough independent
        submaps and, with ``pcm.rival_ratio``, well ahead of its strongest rival. When the kept set changed, it
        replaces the pair's closures in the graph (which counts merges and un-merges); returns whether it did."""
        pc = self.cfg.pcm
        with self.timings.time("pcm"):
            closures = self.closures[robot]
            chains = {r: self.graph.odometry_chain(r) for r in (self.target_robot, robot)}
            if pc.incremental:
                update = self.pcm[robot].extend(closures[len(closures) - new :], chains)
                if not update.changed and pc.rival_ratio is None:
                    return False
                kept = list(update.kept_indices)
                # without PCM nothing is tested for consistency: there is no rival either
                consistency = self.pcm[robot].consistency if pc.rival_ratio is not None and pc.enabled else None
            else:
                res = pcm_select(closures, chains, pc)
                kept, consistency = list(res.kept_indices), res.consistency if pc.enabled else None
            if robot != self.target_robot:
                sources = [a.source.index for a in self.gated[robot]]
                kept = joining(kept, consistency, sources, pc, self.cfg.submaps.sonar_window)
        attempts = [self.gated[robot][k] for k in kept]
        if attempts == self.kept[robot]:
            return False
        self.kept[robot] = attempts
        self.graph.set_closures(self.target_robot, robot, [closures[k] for k in kept])
        return True


def anchored(source: Place, target: Place, pose: Pose2, covariance: FloatArray) -> Closure:
    """The closure of a registration (the source place's submap frame in the target place's, with the covariance of
    that pose) between the keyframes the two places' closures attach to: the pose carried through each place's
    ``anchor_offset``, the covariance (local, GTSAM's convention) through the source offset's adjoint."""
    src_offset, tgt_offset = gtsam.Pose2(*source.anchor_offset), gtsam.Pose2(*target.anchor_offset)
    moved = tgt_offset.compose(gtsam.Pose2(*pose)).compose(src_offset.inverse())
    ad = src_offset.AdjointMap()
    return Closure(target.robot, target.anchor_index, source.robot, source.anchor_index, moved, ad @ covariance @ ad.T)


def joining(kept: list[int], consistency: np.ndarray | None, sources: Sequence[int], cfg: PcmConfig, window: int) -> list[int]:
    """A source robot's kept clique (indices into its closures, ``sources`` their source keyframes) if it may join
    the target's frame, else nothing: its closures must come from ``cfg.min_independent_submaps`` submaps that share
    no keyframe and, with ``cfg.rival_ratio`` (and the closures' ``consistency``), from that many times as many source
    places as the best rival clique (another frame offset: an alias, or not decided yet)."""
    if not kept or independent_submaps([sources[k] for k in kept], window) < cfg.min_independent_submaps:
        return []
    if cfg.rival_ratio is not None and consistency is not None:
        rival = rival_clique(consistency, kept)
        if len({sources[k] for k in kept}) < cfg.rival_ratio * len({sources[k] for k in rival}):
            return []
    return kept


def independent_submaps(source_indices: Sequence[int], window: int) -> int:
    """How many of the source keyframes have submaps (keyframes i-window..i) that share no keyframe with each
    other: the most that can be picked with consecutive picks more than `window` apart (greedy, which is optimal
    on a line)."""
    count, last = 0, None
    for i in sorted(set(source_indices)):
        if last is None or i - last > window:
            count, last = count + 1, i
    return count
