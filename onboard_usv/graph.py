"""The merged GTSAM SE(2) pose graph of every robot (USV LiDAR odometry, AUV DVL odometry, loop closures).

One key space per robot (``gtsam.Symbol(char, keyframe_index)``). The *anchor* robot (the USV; or an AUV for the
single-robot sonar-SLAM baseline) gets a prior on its first keyframe. Each robot's odometry is a chain of between
factors over its keyframes *as received*, in index order (a late keyframe splits the factor it falls into). Loop
closures between any two robots (or one robot and itself) hold the pose of (robot_b, index_b) in the frame of
(robot_a, index_a). A robot joins the solve only once closures connect it to the anchor: it is then initialised
into the merged frame through one of them and all its received keyframes enter the graph. Until then it keeps its
own frame and stays out of the solve, so the system is never indeterminate; its closures with itself (revisits)
are solved there, in a small graph of its own held at its first keyframe, and it joins the merged frame with that
shape. If closures are withdrawn and a robot loses its connection, the solver is rebuilt without it. A merged AUV's
DVL scale is a variable of the solve (``graph.dvl_scale`` estimated, onboard_usv.scaled_odometry): its odometry
factors there stretch each measured step by it.
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from onboard_usv.closure import Closure
from onboard_usv.graph_config import GraphConfig
from onboard_usv.pcm import GraphError, OdometryChain
from onboard_usv.scaled_odometry import scaled_between_factor
from protocol.geometry import FloatArray
from protocol.trajectory import Trajectory

PoseLike = gtsam.Pose2 | tuple[float, float, float] | Sequence[float]
_SYMBOL_CHARS = "uabcdefghijklmnopqrstvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
# a factor's key: ("prior",), ("odo", robot, index_a, index_b), ("scale", robot) or ("lc", Closure.identity())
_FactorKey = tuple[Any, ...]
_SYMBOL_INDEX_BITS = 56
_SCALE_INDEX = (1 << _SYMBOL_INDEX_BITS) - 1  # a robot's DVL scale (graph.dvl_scale estimated): the last index


def _symbol_key(char: str, index: int | np.ndarray) -> Any:
    """GTSAM's Symbol encoding (the character in the top 8 bits, the index below), for one index or an array."""
    return (ord(char) << _SYMBOL_INDEX_BITS) | index


def _copy_value(dst: gtsam.Values, src: gtsam.Values, key: int) -> None:
    """Insert ``src``'s value at ``key`` into ``dst``: a keyframe's Pose2 or a robot's scale (a 1-vector)."""
    if key & _SCALE_INDEX == _SCALE_INDEX:
        dst.insert(key, src.atVector(key))
    else:
        dst.insert(key, src.atPose2(key))


def _pose2(p: PoseLike) -> gtsam.Pose2:
    return p if isinstance(p, gtsam.Pose2) else gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _closure_pose2(c: Closure) -> gtsam.Pose2:
    """The closure's pose; the merged graph is planar, so a Pose3 closure is a GraphError."""
    if not isinstance(c.pose, gtsam.Pose2):
        raise GraphError(f"closure {c.robot_a}->{c.robot_b} carries a {type(c.pose).__name__}, the graph needs Pose2")
    return c.pose


def _robot_pair(robot_a: str, robot_b: str) -> tuple[str, str]:
    """The two robots of a closure in sorted order: the key of their closure set."""
    return (robot_a, robot_b) if robot_a <= robot_b else (robot_b, robot_a)


@dataclass(frozen=True)
class UpdateStats:
    """What one ``update()`` did."""

    elapsed_ms: float
    factors: int
    values: int
    merged: tuple[str, ...]
    rebuilt: bool


@dataclass
class _Robot:
    char: str
    step_sigmas: tuple[float, float, float]
    scale_sigma: float = 0.0  # the odometry's scale error (an AUV's DVL), fraction of the distance
    indices: list[int] = field(default_factory=list)
    stamps: dict[int, float] = field(default_factory=dict)
    poses: dict[int, gtsam.Pose2] = field(default_factory=dict)
    covariances: dict[int, np.ndarray | None] = field(default_factory=dict)
    steps: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # sigmas of the step into a keyframe
    odometry: dict[tuple[int, int], gtsam.NonlinearFactor] = field(default_factory=dict)  # between factors built
    scaled: dict[tuple[int, int], gtsam.NonlinearFactor] = field(default_factory=dict)  # ... with the scale variable
    step_cov: dict[tuple[int, int], FloatArray] = field(default_factory=dict)  # covariances of the steps a -> b
    own_version: int = 0  # bumped when its keyframes or its closures with itself change: its own-frame solve


class MergedGraph:
    """Incremental (iSAM2) or batch (Levenberg-Marquardt) merged pose graph; see the module docstring."""

    def __init__(self, cfg: GraphConfig | None = None, anchor: str = "usv", symbols: Mapping[str, str] | None = None):
        self.cfg = cfg or GraphConfig()
        self.anchor = anchor
        self._symbols = dict(symbols or {})
        self._robots: dict[str, _Robot] = {}
        self._closures: dict[tuple[str, str], list[Closure]] = {}
        self._closures_dirty = False
        self._dirty_pairs: set[tuple[str, str]] = set()  # robot pairs whose closures changed since the last sync
        self._lc: dict[tuple[str, str], set[tuple[object, ...]]] = {}  # per pair: the identities of its closure factors
        self._merged: set[str] = set()
        self.merges: dict[str, int] = {}  # per robot: times it joined the merged frame (a second join is a re-merge)
        self.unmerges: dict[str, int] = {}  # ... and times it left it (its closures were withdrawn)
        self._active: dict[_FactorKey, gtsam.NonlinearFactor] = {}
        self._new: dict[_FactorKey, gtsam.NonlinearFactor] = {}
        self._gone: set[_FactorKey] = set()
        self._new_values = gtsam.Values()
        self._chains: dict[str, OdometryChain] = {}
        self.timings: list[float] = []
        self._cached: dict[str, Trajectory] = {}  # per robot, until its keyframes or (merged) the solve change
        self._solved: tuple[np.ndarray, FloatArray] | None = None  # the solve's keys (ascending) and (x, y, theta)
        self._own: dict[str, tuple[int, dict[int, gtsam.Pose2]]] = {}  # per robot: (own_version, own-frame solve)
        self._reset_solver()

    # ----------------------------------------------------------------- keys and robots
    def key(self, robot: str, index: int) -> int:
        """The GTSAM key of a robot's keyframe: ``gtsam.Symbol(char, index).key()``."""
        return int(_symbol_key(self._robot(robot).char, int(index)))

    def _robot(self, robot: str) -> _Robot:
        if robot not in self._robots:
            raise GraphError(f"unknown robot {robot!r}")
        return self._robots[robot]

    def _ensure_robot(self, robot: str, step_sigmas: tuple[float, float, float], scale_sigma: float = 0.0) -> _Robot:
        if robot not in self._robots:
            used = {r.char for r in self._robots.values()}
            char = self._symbols.get(robot) or next((c for c in _SYMBOL_CHARS if c not in used), None)
            if char is None or char in used:
                raise GraphError(f"no free symbol character for robot {robot!r}")
            self._robots[robot] = _Robot(char, step_sigmas, scale_sigma)
        return self._robots[robot]

    def factor_count(self) -> int:
        """Factors in the graph (priors, odometry and closures), pending ones included."""
        return len(self._active) + len(self._new) - len(self._gone)

    def robots(self) -> list[str]:
        """Robots seen so far, in order of their first keyframe."""
        return list(self._robots)

    def is_merged(self, robot: str) -> bool:
        """Whether the robot is in the solve (the anchor once it has a keyframe; others once connected)."""
        return robot in self._merged

    def same_frame(self, robot_a: str, robot_b: str) -> bool:
        """Whether the two robots' estimates are in one frame (both merged, or one robot)."""
        return robot_a == robot_b or (robot_a in self._merged and robot_b in self._merged)

    # ----------------------------------------------------------------- keyframes
    def add_usv_keyframe(
        self, index: int, stamp: float, odom_pose: PoseLike, step_sigmas: tuple[float, float, float] | None = None
    ) -> bool:
        """A LiDAR-odometry keyframe of the anchor robot (its pose in the odometry frame) and the sigmas (x, y m,
        theta rad) of the odometry step from keyframe ``index - 1`` (default ``odometry_sigmas``)."""
        robot = self._ensure_robot(self.anchor, self.cfg.odometry_sigmas)
        if step_sigmas is not None:
            robot.steps[int(index)] = step_sigmas
        return self._add_keyframe(self.anchor, robot, index, stamp, _pose2(odom_pose), None)

    def add_auv_keyframe(self, robot: str, index: int, stamp: float, own_pose: PoseLike, cov: np.ndarray | None = None) -> bool:
        """A received AUV keyframe: absolute pose in the AUV's own frame and its 3x3 covariance in that frame's
        (x, y, theta) coordinates, as the EKF reports it. Returns False for a duplicate index."""
        state = self._ensure_robot(robot, self.cfg.dvl_odometry_sigmas, self.cfg.dvl_scale_sigma)
        c = None if cov is None else np.asarray(cov, dtype=float).reshape(3, 3)
        return self._add_keyframe(robot, state, index, stamp, _pose2(own_pose), c)

    def _add_keyframe(self, name: str, r: _Robot, index: int, stamp: float, pose: gtsam.Pose2, cov: np.ndarray | None) -> bool:
        index = int(index)
        if index in r.poses:
            return False
        pos = bisect.bisect_left(r.indices, index)
        prev = r.indices[pos - 1] if pos > 0 else None
        nxt = r.indices[pos] if pos < len(r.indices) else None
        r.indices.insert(pos, index)
        r.stamps[index], r.poses[index], r.covariances[index] = float(stamp), pose, cov
        r.own_version += 1
        if nxt is not None:  # a keyframe between two others changes a step: the odometry chain is built again
            self._chains.pop(name, None)
        self._cached.pop(name, None)
        if name == self.anchor and not self._merged:
            self._merged.add(name)
            self._add_value(self.key(name, index), pose)
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(self.cfg.prior_sigmas))
            self._add_factor(("prior",), gtsam.PriorFactorPose2(self.key(name, index), pose, noise))
            self._closures_dirty = True
            return True
        if name not in self._merged:
            return True
        ref = prev if prev is not None else nxt
        assert ref is not None  # a merged robot already had a keyframe before this one
        self._add_value(self.key(name, index), self._estimate_pose(self.key(name, ref)).compose(r.poses[ref].between(pose)))
        if prev is not None and nxt is not None:
            self._remove_factor(("odo", name, prev, nxt))
        for a, b in ((prev, index), (index, nxt)):
            if a is not None and b is not None:
                self._add_factor(("odo", name, a, b), self._merged_odometry_factor(name, r, a, b))
        return True

    def _step_covariance(self, r: _Robot, a: int, b: int) -> FloatArray:
        """Covariance of the odometry a -> b (right perturbation, GTSAM order; computed once per step)."""
        cov = r.step_cov.get((a, b))
        if cov is None:
            cov = r.step_cov[(a, b)] = self._compute_step_covariance(r, a, b)
        return cov

    def _compute_step_covariance(self, r: _Robot, a: int, b: int) -> FloatArray:
        if b == a + 1 and b in r.steps:
            return np.diag(np.square(r.steps[b]))
        ca, cb = r.covariances[a], r.covariances[b]
        if ca is None or cb is None or self.cfg.auv_odometry_covariance == "config":
            scaled: FloatArray = np.diag(np.square(r.step_sigmas)) * abs(b - a)
            return scaled
        pa, pb = r.poses[a], r.poses[b]
        to_body = [np.diag([1.0, 1.0, 1.0]) for _ in range(2)]
        for m, p in zip(to_body, (pa, pb)):
            m[:2, :2] = p.rotation().matrix().T
        sa, sb = (m @ c @ m.T for m, c in zip(to_body, (ca, cb)))
        ad = pa.between(pb).inverse().AdjointMap()
        rel = sb - ad @ sa @ ad.T
        vals, vecs = np.linalg.eigh(0.5 * (rel + rel.T))
        cov: FloatArray = vecs @ np.diag(np.maximum(vals, 0.0)) @ vecs.T + np.diag(np.square(self.cfg.min_odometry_sigmas))
        return cov

    def _odometry_factor(self, name: str, r: _Robot, a: int, b: int) -> gtsam.NonlinearFactor:
        """The between factor a -> b (built once: the received poses and covariances never change)."""
        factor = r.odometry.get((a, b))
        if factor is None:
            cov = self._step_covariance(r, a, b)
            if r.scale_sigma > 0.0:  # the scale error of this step alone (PCM's chain holds it over any span)
                step = r.poses[a].between(r.poses[b])
                u = step.rotation().matrix().T @ step.translation()  # in b's frame
                cov = cov.copy()
                cov[:2, :2] += r.scale_sigma**2 * np.outer(u, u)
            noise = gtsam.noiseModel.Gaussian.Covariance(cov)
            factor = gtsam.BetweenFactorPose2(self.key(name, a), self.key(name, b), r.poses[a].between(r.poses[b]), noise)
            r.odometry[(a, b)] = factor
        return factor

    def _estimates_scale(self, name: str, r: _Robot) -> bool:
        """Whether the robot's DVL scale is a variable of the merged solve (``graph.dvl_scale`` estimated)."""
        return self.cfg.dvl_scale == "estimated" and r.scale_sigma > 0.0 and name != self.anchor

    def _scale_key(self, r: _Robot) -> int:
        return int(_symbol_key(r.char, _SCALE_INDEX))

    def _merged_odometry_factor(self, name: str, r: _Robot, a: int, b: int) -> gtsam.NonlinearFactor:
        """The odometry factor a -> b of the merged solve: on the robot's scale variable when it has one (the
        step's covariance alone: the scale's error is the variable's), else the between factor."""
        if not self._estimates_scale(name, r):
            return self._odometry_factor(name, r, a, b)
        factor = r.scaled.get((a, b))
        if factor is None:
            noise = gtsam.noiseModel.Gaussian.Covariance(self._step_covariance(r, a, b))
            step = r.poses[a].between(r.poses[b])
            factor = r.scaled[(a, b)] = scaled_between_factor(
                self.key(name, a), self.key(name, b), self._scale_key(r), step, noise
            )
        return factor

    def dvl_scale(self, robot: str) -> float | None:
        """A merged robot's DVL-scale estimate (``graph.dvl_scale`` estimated), else None."""
        r = self._robots.get(robot)
        if r is None or robot not in self._merged or not self._estimates_scale(robot, r):
            return None
        key = self._scale_key(r)
        if self._new_values.exists(key):
            return float(self._new_values.atVector(key)[0])
        if self.cfg.solver == "batch":
            return float(self._estimate.atVector(key)[0])
        return float(self._isam.calculateEstimateVector(key)[0])

    def odometry_chain(self, robot: str) -> OdometryChain:
        """The robot's received keyframes in its own frame with the graph's odometry covariances (for PCM); the
        chain of the previous call with the keyframes appended since, when it is a prefix of the new one."""
        r = self._robot(robot)
        chain = self._chains.get(robot)
        if chain is None:
            covs = [self._step_covariance(r, a, b) for a, b in zip(r.indices, r.indices[1:])]
            chain = OdometryChain.from_poses(r.indices, [r.poses[i] for i in r.indices], covs, r.scale_sigma)
        elif len(chain.keys) < len(r.indices):
            m = len(chain.keys)
            covs = [self._step_covariance(r, a, b) for a, b in zip(r.indices[m - 1 :], r.indices[m:])]
            chain = chain.extended(r.indices[m:], [r.poses[i] for i in r.indices[m:]], covs)
        self._chains[robot] = chain
        return chain

    # ----------------------------------------------------------------- closures
    def add_closure(
        self, robot_a: str, index_a: int, robot_b: str, index_b: int, pose: PoseLike, covariance: np.ndarray | None = None
    ) -> None:
        """Add one accepted loop closure between two received keyframes (any pair of robots, or one robot)."""
        c = Closure(robot_a, int(index_a), robot_b, int(index_b), _pose2(pose), covariance)
        pair = _robot_pair(robot_a, robot_b)
        self.set_closures(robot_a, robot_b, [*self._closures.get(pair, []), c])

    def set_closures(self, robot_a: str, robot_b: str, closures: Sequence[Closure]) -> None:
        """Replace the accepted closures between two robots (e.g. after PCM re-selects)."""
        pair = _robot_pair(robot_a, robot_b)
        for c in closures:
            if _robot_pair(c.robot_a, c.robot_b) != pair:
                raise GraphError(f"closure {c.robot_a}->{c.robot_b} given for robot pair {pair}")
            for name, idx in ((c.robot_a, c.index_a), (c.robot_b, c.index_b)):
                if idx not in self._robot(name).poses:
                    raise GraphError(f"closure references keyframe {idx} of {name!r}, which was not received")
        before = [c.identity() for c in self._closures.get(pair, [])]
        self._closures[pair] = list(closures)
        self._closures_dirty = True
        self._dirty_pairs.add(pair)
        if pair[0] == pair[1] and before != [c.identity() for c in closures]:
            self._robot(pair[0]).own_version += 1
            self._cached.pop(pair[0], None)

    def add_inter_robot(
        self, robot: str, auv_index: int, usv_index: int, pose: PoseLike, covariance: np.ndarray | None = None
    ) -> None:
        """An accepted registration: ``pose`` of AUV keyframe auv_index in the frame of USV keyframe usv_index."""
        self.add_closure(self.anchor, usv_index, robot, auv_index, pose, covariance)

    def set_inter_robot(self, robot: str, closures: Sequence[tuple[int, int, PoseLike, np.ndarray | None]]) -> None:
        """Replace the AUV's accepted inter-robot closures by (auv_index, usv_index, pose, covariance) tuples."""
        self.set_closures(
            self.anchor, robot, [Closure(self.anchor, int(u), robot, int(a), _pose2(p), info) for a, u, p, info in closures]
        )

    def _closure_factor(self, c: Closure) -> gtsam.NonlinearFactor:
        noise: gtsam.noiseModel.Base
        if self.cfg.closure_noise == "information" and c.covariance is not None:
            noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(c.covariance, dtype=float))
        else:
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(self.cfg.registration_sigmas))
        if self.cfg.robust_kernel != "none":
            kernel: dict[str, Callable[[float], gtsam.noiseModel.mEstimator.Base]] = {
                "huber": gtsam.noiseModel.mEstimator.Huber.Create,
                "cauchy": gtsam.noiseModel.mEstimator.Cauchy.Create,
            }
            noise = gtsam.noiseModel.Robust.Create(kernel[self.cfg.robust_kernel](self.cfg.robust_kernel_width), noise)
        return gtsam.BetweenFactorPose2(self.key(c.robot_a, c.index_a), self.key(c.robot_b, c.index_b), _closure_pose2(c), noise)

    def _sync_closures(self) -> tuple[bool, bool]:
        """Merge newly connected robots, diff the active closure set. Returns (robot joined, robot lost)."""
        self._closures_dirty = False
        reachable = [self.anchor] if self.anchor in self._merged else []
        joins: list[Closure] = []
        for name in reachable:
            for pair, closures in self._closures.items():
                if name not in pair:
                    continue
                other = pair[1] if pair[0] == name else pair[0]
                if closures and other not in reachable:
                    reachable.append(other)
                    joins.append(closures[0])
        lost = self._merged - set(reachable)
        if lost:
            self._unmerge(lost)
        joined = False
        for c in joins:
            new = c.robot_b if c.robot_b not in self._merged else c.robot_a
            if new in self._merged:
                continue
            self._merge(new, c)
            joined = True
        # closure factors change only for the pairs given new closures, unless a robot joined or left the frame
        for pair in list(self._closures) if joined or lost else self._dirty_pairs:
            closures = self._closures.get(pair, [])
            merged = pair[0] in self._merged and pair[1] in self._merged
            wanted = {c.identity(): c for c in closures} if merged else {}
            have = self._lc.get(pair, set())
            for ident in have - wanted.keys():
                self._remove_factor(("lc", ident))
            for ident, c in wanted.items():
                if ident not in have:
                    self._add_factor(("lc", ident), self._closure_factor(c))
            self._lc[pair] = set(wanted)
        self._dirty_pairs.clear()
        return joined, bool(lost)

    def _merge(self, name: str, c: Closure) -> None:
        """Initialise robot ``name`` into the merged frame through closure c and add its keyframes and odometry."""
        r = self._robot(name)
        own = self._own_poses(name)
        pose = _closure_pose2(c)
        if c.robot_b == name:
            g = self._estimate_pose(self.key(c.robot_a, c.index_a)).compose(pose)
            offset = g.compose(own[c.index_b].inverse())
        else:
            g = self._estimate_pose(self.key(c.robot_b, c.index_b)).compose(pose.inverse())
            offset = g.compose(own[c.index_a].inverse())
        self._merged.add(name)
        self.merges[name] = self.merges.get(name, 0) + 1
        for i in r.indices:
            self._add_value(self.key(name, i), offset.compose(own[i]))
        if self._estimates_scale(name, r):
            key = self._scale_key(r)
            self._new_values.insert(key, np.array([1.0]))
            noise = gtsam.noiseModel.Isotropic.Sigma(1, r.scale_sigma)
            self._add_factor(("scale", name), gtsam.PriorFactorVector(key, np.array([1.0]), noise))
        for a, b in zip(r.indices, r.indices[1:]):
            self._add_factor(("odo", name, a, b), self._merged_odometry_factor(name, r, a, b))

    def _unmerge(self, names: set[str]) -> None:
        self._merged -= names
        for n in names:
            self.unmerges[n] = self.unmerges.get(n, 0) + 1
        dropped = {k for n in names for k in self._value_keys(n)}
        for k in [k for k in (*self._active, *self._new) if k[0] in ("odo", "scale") and k[1] in names]:
            self._remove_factor(k)
        keep = gtsam.Values()  # their closure factors go with the pairs' diff in _sync_closures
        for key in self._new_values.keys():
            if key not in dropped:
                _copy_value(keep, self._new_values, key)
        self._new_values = keep

    def _value_keys(self, name: str) -> list[int]:
        """The keys of a robot's values in the merged solve: its keyframes' poses and its scale, if it has one."""
        r = self._robot(name)
        keys = [self.key(name, i) for i in r.indices]
        return [*keys, self._scale_key(r)] if self._estimates_scale(name, r) else keys

    # ----------------------------------------------------------------- solver
    def _reset_solver(self) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = self.cfg.relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._isam_index: dict[_FactorKey, int] = {}
        self._estimate = gtsam.Values()
        self._n_values = 0

    def _add_factor(self, fkey: _FactorKey, factor: gtsam.NonlinearFactor) -> None:
        self._gone.discard(fkey)
        self._new[fkey] = factor

    def _remove_factor(self, fkey: _FactorKey) -> None:
        if self._new.pop(fkey, None) is None and fkey in self._active:
            self._gone.add(fkey)

    def _add_value(self, key: int, pose: gtsam.Pose2) -> None:
        self._new_values.insert(key, pose)

    def _estimate_pose(self, key: int) -> gtsam.Pose2:
        if self._new_values.exists(key):
            return self._new_values.atPose2(key)
        if self.cfg.solver == "batch":
            return self._estimate.atPose2(key)
        return self._isam.calculateEstimatePose2(key)

    def update(self) -> UpdateStats:
        """Push pending keyframes and closure changes into the solver and optimise."""
        t0 = time.perf_counter()
        before = set(self._merged)
        joined, lost = self._sync_closures() if self._closures_dirty else (False, False)
        if lost:
            self._rebuild()
        if self.cfg.solver == "batch":
            self._update_batch()
        else:
            self._update_isam2(self.cfg.merge_iterations if joined or lost else 0)
        ms = (time.perf_counter() - t0) * 1e3
        self.timings.append(ms)
        self._solved = None
        for name in before | self._merged:  # the solve moved the merged robots; the others keep their own frames
            self._cached.pop(name, None)
        return UpdateStats(ms, len(self._active), self._n_values, tuple(sorted(self._merged)), lost)

    def _rebuild(self) -> None:
        """Restart the solver from the current estimate of the robots still merged (a robot was disconnected)."""
        current = self._values()
        keep = {k for n in self._merged for k in self._value_keys(n)}
        values = gtsam.Values()
        for key in current.keys():
            if key in keep:
                _copy_value(values, current, key)
        for key in self._new_values.keys():
            if key in keep and not values.exists(key):
                _copy_value(values, self._new_values, key)
        pending = {k: f for k, f in self._active.items() if k not in self._gone}
        pending.update(self._new)
        self._active, self._new, self._gone = {}, pending, set()
        self._new_values = values
        self._reset_solver()

    def _update_isam2(self, extra_iterations: int) -> None:
        graph = gtsam.NonlinearFactorGraph()
        keys = list(self._new)
        for k in keys:
            graph.add(self._new[k])
        removed = [self._isam_index.pop(k) for k in self._gone]
        if graph.size() or self._new_values.size() or removed:
            result = self._isam.update(graph, self._new_values, removed)
            for k, idx in zip(keys, result.getNewFactorsIndices()):
                self._isam_index[k] = int(idx)
            for _ in range(extra_iterations):
                self._isam.update()
        self._commit()

    def _update_batch(self) -> None:
        for key in self._new_values.keys():
            _copy_value(self._estimate, self._new_values, key)
        self._commit()
        graph = self._active_graph()
        if graph.size():
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(self.cfg.batch_max_iterations)
            self._estimate = gtsam.LevenbergMarquardtOptimizer(graph, self._estimate, params).optimize()

    def _active_graph(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for f in self._active.values():
            graph.add(f)
        return graph

    def _values(self) -> gtsam.Values:
        return self._estimate if self.cfg.solver == "batch" else self._isam.calculateEstimate()

    def factor_graph(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The merged graph's factors as of the last ``update()`` and the solver's estimate of its variables: what
        ``graph.error(values)`` and a batch optimiser from ``values`` check the incremental solution against."""
        return self._active_graph(), self._values()

    def _commit(self) -> None:
        for k in self._gone:
            self._active.pop(k, None)
        self._active.update(self._new)
        self._n_values += self._new_values.size()
        self._new, self._gone = {}, set()
        self._new_values = gtsam.Values()

    # ----------------------------------------------------------------- results
    def estimate(self) -> dict[str, Trajectory]:
        """Per robot: merged-frame estimates (``is_merged``) or its own-frame received poses (z = 0). Each
        robot's trajectory is computed once and shared until its keyframes change or, for a merged robot, the
        next ``update()``."""
        return {name: self._trajectory(name) for name in self._robots}

    def pose(self, robot: str, index: int) -> tuple[float, float, float] | None:
        """One keyframe's estimate (merged frame, or the robot's own), None if it was not received."""
        if robot not in self._robots:
            return None
        tr = self._trajectory(robot)
        row = int(np.searchsorted(tr.index, index))
        if row >= len(tr.index) or tr.index[row] != index:
            return None
        return (float(tr.xyz[row, 0]), float(tr.xyz[row, 1]), float(tr.yaw[row]))

    def positions(self, robot: str, indices: Sequence[int]) -> np.ndarray:
        """(n, 2) estimated positions of the robot's received keyframes ``indices``."""
        tr = self._trajectory(robot)
        return tr.xy[np.searchsorted(tr.index, np.asarray(indices, dtype=np.int64))]

    def _trajectory(self, name: str) -> Trajectory:
        tr = self._cached.get(name)
        if tr is None:
            r = self._robot(name)
            poses = self._merged_poses(name, r) if name in self._merged else self._own_rows(name, r)
            tr = Trajectory.from_se2([r.stamps[i] for i in r.indices], poses, index=r.indices)
            self._cached[name] = tr
        return tr

    def _own_rows(self, name: str, r: _Robot) -> FloatArray:
        own = self._own_poses(name)
        return np.array([(p.x(), p.y(), p.theta()) for p in (own[i] for i in r.indices)], dtype=float).reshape(-1, 3)

    def _merged_poses(self, name: str, r: _Robot) -> FloatArray:
        """(n, 3) rows of a merged robot's keyframes: the solve's, or the pending initial value of a keyframe
        added since."""
        if self._solved is None:
            values = self._values()
            keys = np.fromiter(values.keys(), dtype=np.uint64)
            poses = keys[(keys & np.uint64(_SCALE_INDEX)) != np.uint64(_SCALE_INDEX)]  # extractPose2's rows, in order
            self._solved = (poses, gtsam.utilities.extractPose2(values))
        keys, rows = self._solved
        wanted = _symbol_key(r.char, np.asarray(r.indices, dtype=np.uint64))
        at = np.minimum(np.searchsorted(keys, wanted), max(len(keys) - 1, 0))
        found = keys[at] == wanted if len(keys) else np.zeros(len(wanted), dtype=bool)
        out = np.zeros((len(wanted), 3))
        out[found] = rows[at[found]]
        for row in np.flatnonzero(~found):
            key, i = int(wanted[row]), r.indices[row]
            p = self._new_values.atPose2(key) if self._new_values.exists(key) else r.poses[i]
            out[row] = (p.x(), p.y(), p.theta())
        return out

    def _own_poses(self, name: str) -> dict[int, gtsam.Pose2]:
        """A robot's keyframes in its own frame: as received, or with its closures with itself solved (batch
        Levenberg-Marquardt over its odometry and those closures, its first keyframe held at its received pose).
        Solved again only when its keyframes or those closures change."""
        r = self._robot(name)
        closures = self._closures.get((name, name), [])
        if not closures:
            return r.poses
        cached = self._own.get(name)
        if cached is not None and cached[0] == r.own_version:
            return cached[1]
        graph = gtsam.NonlinearFactorGraph()
        first = r.indices[0]
        graph.add(
            gtsam.PriorFactorPose2(
                self.key(name, first), r.poses[first], gtsam.noiseModel.Diagonal.Sigmas(np.array(self.cfg.prior_sigmas))
            )
        )
        for a, b in zip(r.indices, r.indices[1:]):
            graph.add(self._odometry_factor(name, r, a, b))
        for c in closures:
            graph.add(self._closure_factor(c))
        initial = gtsam.Values()
        previous = cached[1] if cached is not None else {}
        prev = None
        for i in r.indices:  # warm start: the last solve, and new keyframes placed by their odometry from it
            if i in previous:
                guess = previous[i]
            elif prev is None:
                guess = r.poses[i]
            else:
                guess = initial.atPose2(self.key(name, prev)).compose(r.poses[prev].between(r.poses[i]))
            initial.insert(self.key(name, i), guess)
            prev = i
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.cfg.batch_max_iterations)
        values = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
        solved = {i: values.atPose2(self.key(name, i)) for i in r.indices}
        self._own[name] = (r.own_version, solved)
        return solved
