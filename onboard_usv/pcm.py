"""Pairwise consistency maximisation (PCM) of loop closures, generic over gtsam.Pose2 / gtsam.Pose3.

A closure ``Z`` is the pose of keyframe ``index_b`` of robot ``b`` in the frame of keyframe ``index_a`` of robot ``a``.
Through each robot's odometry chain (absolute poses ``P`` in its own frame) it implies the frame offset
``W = P_a Z P_b^-1`` (robot b's frame in robot a's frame). Two closures p, q of the same robot pair are consistent
when ``W_p^-1 W_q`` -- the conjugate of the loop ``Z_p^-1 T^a_{a_p a_q} Z_q T^b_{b_q b_p}`` -- is the identity up to
its propagated covariance (both closures plus the odometry between their keyframes on both chains): the squared
Mahalanobis distance is tested against a chi-square bound. Intra-robot closures (a == b) are first checked
against the odometry chain (``W = I``), as Kimera-RPGO does. The kept set per robot pair is an exact maximum
clique of the consistency graph. Covariances are in GTSAM's right-perturbation tangent order.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TypeVar

import gtsam
import numpy as np
from scipy.special import chdtri

from onboard_usv.closure import Closure
from onboard_usv.graph_config import PcmConfig
from onboard_usv.lie_batch import LieGroup, lie_group_of
from onboard_usv.max_clique import maximum_clique
from protocol.errors import WaterlineError
from protocol.geometry import FloatArray

_Pose = TypeVar("_Pose", gtsam.Pose2, gtsam.Pose3)


class GraphError(WaterlineError):
    """A pose-graph input is inconsistent (unknown robot or keyframe, wrong pose type, bad covariance)."""


@dataclass(frozen=True)
class OdometryChain:
    """One robot's keyframes in its own frame with the first-order covariance of their odometry.

    ``cumulative[k]`` is the covariance of keyframe k's left (world) perturbation accumulated from the first
    keyframe, so the odometry between keyframes i and j has right covariance
    ``Ad(P_j)^-1 |cumulative[j] - cumulative[i]| Ad(P_j)^-T``. ``scale_sigma`` is the 1-sigma error of the
    odometry's scale, one factor for the whole chain (a DVL's sound speed): it adds ``scale_sigma^2 d d^T`` to the
    translation of that covariance, ``d`` the displacement from keyframe i to j in the chain's frame, which grows
    with the distance between them, not with its square root as independent steps do (``difference``).
    """

    group: LieGroup
    keys: np.ndarray
    poses: FloatArray
    cumulative: FloatArray
    scale_sigma: float = 0.0

    @classmethod
    def from_poses(
        cls,
        keys: Sequence[int],
        poses: Sequence[gtsam.Pose2 | gtsam.Pose3],
        edge_covariances: Sequence[FloatArray],
        scale_sigma: float = 0.0,
    ) -> OdometryChain:
        """Chain from absolute poses (ascending keys) and the covariance of each step ``keys[k] -> keys[k+1]``."""
        if not poses:
            raise GraphError("an odometry chain needs at least one pose")
        group = lie_group_of(poses[0])
        keys_arr = np.asarray(keys, dtype=np.int64)
        if len(keys_arr) != len(poses) or len(edge_covariances) != len(poses) - 1:
            raise GraphError("odometry chain: need one key per pose and one covariance per step")
        if np.any(np.diff(keys_arr) <= 0):
            raise GraphError("odometry chain keys must be strictly ascending")
        mats = group.matrices(list(poses))
        steps = np.asarray(edge_covariances, dtype=float).reshape(-1, group.dim, group.dim)
        ad = group.adjoint(mats[1:])
        world = ad @ steps @ np.swapaxes(ad, -1, -2)
        cumulative = np.concatenate([np.zeros((1, group.dim, group.dim)), np.cumsum(world, axis=0)])
        return cls(group, keys_arr, mats, cumulative, scale_sigma)

    def extended(
        self, keys: Sequence[int], poses: Sequence[gtsam.Pose2 | gtsam.Pose3], edge_covariances: Sequence[FloatArray]
    ) -> OdometryChain:
        """This chain with keyframes appended: ``keys`` (ascending, after its last), their poses, and the covariance of
        each new step (the first from its last keyframe). The same arrays as ``from_poses`` of the whole chain."""
        keys_arr = np.asarray(keys, dtype=np.int64)
        if len(keys_arr) != len(poses) or len(edge_covariances) != len(poses):
            raise GraphError("odometry chain: need one key, pose and step covariance per appended keyframe")
        if not len(keys_arr):
            return self
        if np.any(np.diff(np.concatenate((self.keys[-1:], keys_arr))) <= 0):
            raise GraphError("odometry chain keys must be strictly ascending")
        g = self.group
        mats = g.matrices(list(poses))
        steps = np.asarray(edge_covariances, dtype=float).reshape(-1, g.dim, g.dim)
        ad = g.adjoint(mats)
        world = ad @ steps @ np.swapaxes(ad, -1, -2)
        cumulative = np.cumsum(np.concatenate((self.cumulative[-1:], world)), axis=0)[1:]  # the sums from_poses adds
        return OdometryChain(
            g,
            np.concatenate((self.keys, keys_arr)),
            np.concatenate((self.poses, mats)),
            np.concatenate((self.cumulative, cumulative)),
            self.scale_sigma,
        )

    @classmethod
    def from_betweens(
        cls,
        keys: Sequence[int],
        first_pose: _Pose,
        betweens: Sequence[_Pose],
        covariances: Sequence[FloatArray],
        scale_sigma: float = 0.0,
    ) -> OdometryChain:
        """Chain from a first pose and the odometry measurements between consecutive keys (g2o / factor form)."""
        poses = [first_pose]
        for b in betweens:
            poses.append(poses[-1].compose(b))
        return cls.from_poses(keys, poses, covariances, scale_sigma)

    def positions(self, keys: Sequence[int] | np.ndarray) -> np.ndarray:
        """Row of each key in the chain; raises GraphError for a key not in it."""
        keys_arr = np.asarray(keys, dtype=np.int64)
        pos = np.searchsorted(self.keys, keys_arr)
        pos_c = np.minimum(pos, len(self.keys) - 1)
        if np.any(self.keys[pos_c] != keys_arr):
            missing = keys_arr[self.keys[pos_c] != keys_arr]
            raise GraphError(f"keyframe(s) {missing.tolist()[:5]} not in the odometry chain")
        return pos_c

    def between(self, key_i: int, key_j: int) -> tuple[object, FloatArray]:
        """Odometry from keyframe i to keyframe j: (pose of j in i's frame, its right covariance)."""
        i, j = self.positions([key_i, key_j])
        t = self.group.inverse(self.poses[i]) @ self.poses[j]
        ad_inv = self.group.adjoint(self.group.inverse(self.poses[j]))
        d_c = self.difference(np.array([i]), np.array([j]))[0]
        return self.group.pose(t), ad_inv @ d_c @ ad_inv.T

    def difference(self, i: np.ndarray, j: np.ndarray) -> FloatArray:
        """Left (world) covariance of the odometry between rows i and j, elementwise: ``cumulative[max] -
        cumulative[min]`` plus the scale term on the translation (SE(2) tangent (x, y, theta), SE(3) GTSAM's
        (rotation, translation))."""
        sign = np.where(j >= i, 1.0, -1.0)[:, None, None]
        diff: FloatArray = sign * (self.cumulative[j] - self.cumulative[i])
        if self.scale_sigma > 0.0:
            t = slice(0, 2) if self.group.dim == 3 else slice(3, 6)
            diff[:, t, t] += self.scale_term(i, j)
        return diff

    def scale_term(self, i: np.ndarray, j: np.ndarray) -> FloatArray:
        """``scale_sigma^2 d d^T`` between rows i and j, elementwise: (n, 2, 2) for SE(2), (n, 3, 3) for SE(3)."""
        n = self.poses.shape[-1] - 1  # translation size
        d = self.poses[j, :n, n] - self.poses[i, :n, n]
        term: FloatArray = self.scale_sigma**2 * d[:, :, None] * d[:, None, :]
        return term


@dataclass(frozen=True)
class PcmTimings:
    """Milliseconds spent in one ``pcm_select`` call."""

    consistency_ms: float
    clique_ms: float
    total_ms: float


@dataclass(frozen=True)
class PcmResult:
    """Outcome of PCM over a list of closures (indices refer to that list)."""

    kept_indices: tuple[int, ...]
    odometry_rejected: tuple[int, ...]
    consistency: np.ndarray  # (n, n) bool: pairwise consistent (False across robot pairs)
    distances: FloatArray  # (n, n) squared Mahalanobis distance of each pair (inf across robot pairs)
    odometry_distances: FloatArray  # (n,) squared distance to the odometry chain (nan for inter-robot closures)
    pairwise_threshold: float
    odometry_threshold: float
    timings: PcmTimings


def chi2_bound(confidence: float, dof: int) -> float:
    """The chi-square quantile: squared Mahalanobis bound at ``confidence`` for ``dof`` degrees of freedom."""
    return float(chdtri(dof, 1.0 - confidence))


def pcm_bounds(cfg: PcmConfig, dof: int) -> tuple[float, float]:
    """(pairwise, odometry) bounds on the squared Mahalanobis distance: explicit thresholds or chi-square."""
    pair = cfg.pairwise_threshold if cfg.pairwise_threshold is not None else chi2_bound(cfg.pairwise_confidence, dof)
    odo = cfg.odometry_threshold if cfg.odometry_threshold is not None else chi2_bound(cfg.odometry_confidence, dof)
    return pair, odo


@dataclass(frozen=True)
class _Offsets:
    """Per closure of one robot pair: frame offset W, its inverse's adjoint, closure covariance S in a's world."""

    w: FloatArray
    w_inv: FloatArray
    ad_w_inv: FloatArray
    s: FloatArray
    rows_a: np.ndarray
    rows_b: np.ndarray


def _offsets(group: LieGroup, closures: list[Closure], chain_a: OdometryChain, chain_b: OdometryChain) -> _Offsets:
    z = group.matrices([c.pose for c in closures])
    if any(c.covariance is None for c in closures):
        raise GraphError("PCM needs the covariance of every closure")
    cov = np.stack([np.asarray(c.covariance, dtype=float) for c in closures])
    rows_a = chain_a.positions([c.index_a for c in closures])
    rows_b = chain_b.positions([c.index_b for c in closures])
    g = chain_a.poses[rows_a] @ z
    w = g @ group.inverse(chain_b.poses[rows_b])
    ad_g = group.adjoint(g)
    s = ad_g @ cov @ np.swapaxes(ad_g, -1, -2)
    w_inv = group.inverse(w)
    return _Offsets(w, w_inv, group.adjoint(w_inv), s, rows_a, rows_b)


def _mahalanobis_sq(r: FloatArray, cov: FloatArray) -> FloatArray:
    d2: FloatArray = np.einsum("...i,...i->...", r, np.linalg.solve(cov, r[..., None])[..., 0])
    return d2


def _odometry_distances(group: LieGroup, off: _Offsets, chain: OdometryChain) -> FloatArray:
    ad_w = group.adjoint(off.w)
    d_c = chain.difference(off.rows_a, off.rows_b)
    cov = off.s + ad_w @ d_c @ np.swapaxes(ad_w, -1, -2)
    return _mahalanobis_sq(group.log(off.w), cov)


def _pair_distances(
    group: LieGroup, off: _Offsets, chain_a: OdometryChain, chain_b: OdometryChain, p: np.ndarray, q: np.ndarray
) -> FloatArray:
    """Squared Mahalanobis distance of ``log(W_p^-1 W_q)`` for each pair (p[k], q[k]) under
    ``Ad(W_q^-1) (S_p + S_q + odom_a) Ad(W_q^-1)^T + odom_b``, the loop's covariance moved by congruence."""
    if group.dim == 3:
        return _pair_distances_se2(off, chain_a, chain_b, p, q)
    r = group.log(off.w_inv[p] @ off.w[q])
    d_a = chain_a.difference(off.rows_a[p], off.rows_a[q])
    d_b = chain_b.difference(off.rows_b[p], off.rows_b[q])
    ad = off.ad_w_inv[q]
    cov = ad @ (off.s[p] + off.s[q] + d_a) @ np.swapaxes(ad, -1, -2) + d_b
    return _mahalanobis_sq(r, cov)


def _pairwise_distances(group: LieGroup, off: _Offsets, chain_a: OdometryChain, chain_b: OdometryChain) -> FloatArray:
    """(n, n) symmetric matrix of ``_pair_distances`` over every pair p < q (zero diagonal)."""
    n = len(off.w)
    p, q = np.triu_indices(n, k=1)
    out = np.zeros((n, n))
    out[p, q] = out[q, p] = _pair_distances(group, off, chain_a, chain_b, p, q)
    return out


def _sym6(m: FloatArray) -> tuple[FloatArray, ...]:
    """The six distinct entries (00, 01, 02, 11, 12, 22) of stacked symmetric 3x3 matrices."""
    return m[..., 0, 0], m[..., 0, 1], m[..., 0, 2], m[..., 1, 1], m[..., 1, 2], m[..., 2, 2]


def _pair_distances_se2(
    off: _Offsets, chain_a: OdometryChain, chain_b: OdometryChain, p: np.ndarray, q: np.ndarray
) -> FloatArray:
    """SE(2) closed form of the same distance, elementwise over the pairs."""
    wx, wy = off.w[:, 0, 2], off.w[:, 1, 2]
    c, s = off.w[:, 0, 0], off.w[:, 1, 0]
    # Delta = W_p^-1 W_q; its rotation by angle-difference identities (one arctan2, no other transcendental)
    dx, dy = wx[q] - wx[p], wy[q] - wy[p]
    tx, ty = c[p] * dx + s[p] * dy, -s[p] * dx + c[p] * dy
    sin_w = s[q] * c[p] - c[q] * s[p]
    cos_w = c[q] * c[p] + s[q] * s[p]
    w = np.arctan2(sin_w, cos_w)
    small = np.abs(w) < 1e-8
    ws = np.where(small, 1.0, w)
    va = np.where(small, 1.0 - w * w / 6.0, sin_w / ws)
    vb = np.where(small, 0.5 * w, (1.0 - cos_w) / ws)
    det_v = va * va + vb * vb
    r0, r1, r2 = (va * tx + vb * ty) / det_v, (-vb * tx + va * ty) / det_v, w
    # X = S_p + S_q + odometry of robot a between the two closures
    rows_a, rows_b = off.rows_a, off.rows_b
    sign_a = np.where(rows_a[q] >= rows_a[p], 1.0, -1.0)
    sign_b = np.where(rows_b[q] >= rows_b[p], 1.0, -1.0)
    s6 = _sym6(off.s)
    ca6, cb6 = _sym6(chain_a.cumulative[rows_a]), _sym6(chain_b.cumulative[rows_b])
    xx, xy, xt, yy, yt, tt = (sp[p] + sp[q] + sign_a * (ca[q] - ca[p]) for sp, ca in zip(s6, ca6))
    if chain_a.scale_sigma > 0.0:
        sa = chain_a.scale_term(rows_a[p], rows_a[q])
        xx, xy, yy = xx + sa[:, 0, 0], xy + sa[:, 0, 1], yy + sa[:, 1, 1]
    # congruence by Ad(W_q^-1) = [[R_q^T, u], [0, 1]], u = (y', -x') with (x', y') = -R_q^T t_q
    ux = (s * wx - c * wy)[q]
    uy = (c * wx + s * wy)[q]
    a00, a01, a10, a11 = c[q], s[q], -s[q], c[q]
    rbx, rby = a00 * xt + a01 * yt, a10 * xt + a11 * yt
    m00 = a00 * a00 * xx + 2 * a00 * a01 * xy + a01 * a01 * yy
    m01 = a00 * a10 * xx + (a00 * a11 + a01 * a10) * xy + a01 * a11 * yy
    m11 = a10 * a10 * xx + 2 * a10 * a11 * xy + a11 * a11 * yy
    k00 = m00 + 2 * ux * rbx + tt * ux * ux + sign_b * (cb6[0][q] - cb6[0][p])
    k01 = m01 + ux * rby + rbx * uy + tt * ux * uy + sign_b * (cb6[1][q] - cb6[1][p])
    k11 = m11 + 2 * uy * rby + tt * uy * uy + sign_b * (cb6[3][q] - cb6[3][p])
    if chain_b.scale_sigma > 0.0:
        sb = chain_b.scale_term(rows_b[p], rows_b[q])
        k00, k01, k11 = k00 + sb[:, 0, 0], k01 + sb[:, 0, 1], k11 + sb[:, 1, 1]
    k02 = rbx + tt * ux + sign_b * (cb6[2][q] - cb6[2][p])
    k12 = rby + tt * uy + sign_b * (cb6[4][q] - cb6[4][p])
    k22 = tt + sign_b * (cb6[5][q] - cb6[5][p])
    # r^T K^-1 r with the adjugate of the symmetric 3x3 K
    i00, i01, i02 = k11 * k22 - k12 * k12, k02 * k12 - k01 * k22, k01 * k12 - k02 * k11
    i11, i12, i22 = k00 * k22 - k02 * k02, k01 * k02 - k00 * k12, k00 * k11 - k01 * k01
    det = k00 * i00 + k01 * i01 + k02 * i02
    quad = i00 * r0 * r0 + i11 * r1 * r1 + i22 * r2 * r2 + 2 * (i01 * r0 * r1 + i02 * r0 * r2 + i12 * r1 * r2)
    d2: FloatArray = quad / det
    return d2


def _normalised(c: Closure, group: LieGroup, first: str) -> Closure:
    """The closure expressed from robot ``first`` (inverse pose, covariance of the inverse's right noise)."""
    if c.robot_a == first:
        return c
    ad = group.adjoint(c.pose.matrix())
    cov = ad @ np.asarray(c.covariance, dtype=float) @ ad.T
    return Closure(c.robot_b, c.index_b, c.robot_a, c.index_a, c.pose.inverse(), cov)


def pcm_select(closures: Sequence[Closure], chains: Mapping[str, OdometryChain], cfg: PcmConfig) -> PcmResult:
    """Keep the largest pairwise-consistent subset of ``closures`` per robot pair.

    ``chains`` maps every robot named in a closure to its odometry chain. Closures of different robot pairs are
    never compared; each pair gets its own exact maximum clique (rejected whole if smaller than
    ``cfg.min_clique_size``). With ``cfg.enabled`` false every closure is kept and nothing is computed.
    """
    t0 = time.perf_counter()
    n = len(closures)
    consistency = np.zeros((n, n), dtype=bool)
    distances = np.full((n, n), np.inf)
    odo = np.full(n, np.nan)
    group = lie_group_of(closures[0].pose) if n else None
    dof = group.dim if group else 3
    pair_bound, odo_bound = pcm_bounds(cfg, dof)
    if group is None or not cfg.enabled:
        ms = (time.perf_counter() - t0) * 1e3
        return PcmResult(tuple(range(n)), (), consistency, distances, odo, pair_bound, odo_bound, PcmTimings(ms, 0.0, ms))

    groups: dict[tuple[str, str], list[int]] = {}
    for k, c in enumerate(closures):
        if lie_group_of(c.pose) is not group:
            raise GraphError("all closures passed to pcm_select must share one pose type")
        for robot in (c.robot_a, c.robot_b):
            if robot not in chains:
                raise GraphError(f"no odometry chain for robot {robot!r}")
        # one orientation per pair, whichever order the closures come in: the first-order loop distance is not
        # exactly invariant under inverting every closure, so the incremental PCM must agree on it
        ra, rb = sorted((c.robot_a, c.robot_b))
        pair = (ra, rb)
        groups.setdefault(pair, []).append(k)

    odometry_rejected: list[int] = []
    survivors: dict[tuple[str, str], np.ndarray] = {}
    for (ra, rb), members in groups.items():
        idx = np.asarray(members)
        group_closures = [_normalised(closures[i], group, ra) for i in members]
        off = _offsets(group, group_closures, chains[ra], chains[rb])
        if ra == rb and cfg.odometry_check:
            d = _odometry_distances(group, off, chains[ra])
            odo[idx] = d
            ok = d < odo_bound
            odometry_rejected.extend(idx[~ok].tolist())
            if not ok.all():
                idx = idx[ok]
                off = _Offsets(*(getattr(off, f)[ok] for f in _Offsets.__dataclass_fields__))
        if len(idx) > 1:
            d = _pairwise_distances(group, off, chains[ra], chains[rb])
            distances[np.ix_(idx, idx)] = d
            consistency[np.ix_(idx, idx)] = d < pair_bound
            np.fill_diagonal(distances, np.inf)
        survivors[(ra, rb)] = idx
    t1 = time.perf_counter()

    kept: list[int] = []
    for idx in survivors.values():
        if len(idx) == 0:
            continue
        clique = idx[maximum_clique(consistency[np.ix_(idx, idx)])]
        if len(clique) >= cfg.min_clique_size:
            kept.extend(clique.tolist())
    t2 = time.perf_counter()
    timings = PcmTimings((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t2 - t0) * 1e3)
    return PcmResult(
        tuple(sorted(kept)), tuple(sorted(odometry_rejected)), consistency, distances, odo, pair_bound, odo_bound, timings
    )


def rival_clique(consistency: np.ndarray, kept: Sequence[int]) -> list[int]:
    """A maximum clique (ascending indices) among the closures consistent with none of ``kept``: the strongest
    frame offset that competes with the kept one (empty when every closure agrees with some kept closure)."""
    adj = np.asarray(consistency, dtype=bool)
    kept_arr = np.asarray(kept, dtype=np.int64)
    outside = np.ones(len(adj), dtype=bool)
    outside[kept_arr] = False
    if len(kept_arr):
        outside &= ~adj[:, kept_arr].any(axis=1)
    idx = np.flatnonzero(outside)
    if not len(idx):
        return []
    return [int(i) for i in idx[maximum_clique(adj[np.ix_(idx, idx)])]]
