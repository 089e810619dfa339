"""The USV half: VLP-32C packets, VN-100 attitude and modem frames in, one merged estimate out.

A short composition of three stages over one merged GTSAM graph: the LiDAR front end (keyframes with LiDAR
submaps), the AUV chains (keyframes with sonar submaps, per trajectory segment), and the loop closers (candidates,
registration, gates, PCM): LiDAR to sonar, each robot with itself (revisits), and optionally sonar to sonar
between AUV segments. The same object runs live and in replay; ``result()`` is what the outputs are written from.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

from drivers.source import RawMessage, RobotInfo
from drivers.topics import MODEM_RX
from onboard_usv.auv_chains import AuvChains, AuvKeyframe, ChainStats
from onboard_usv.candidates import Place
from onboard_usv.config import UsvConfig
from onboard_usv.graph import MergedGraph
from onboard_usv.lidar_frontend import LidarFrontEnd, UsvKeyframe
from onboard_usv.loop_closer import Attempt, CloserStats, LoopCloser
from onboard_usv.scheduler import RegistrationBudget, SchedulerStats
from onboard_usv.submaps import Submap, window_anchor
from onboard_usv.worker import Worker
from protocol.config import FrameConfig
from protocol.frames import FrameStats
from protocol.timings import Timings
from protocol.trajectory import Trajectory


@dataclass(frozen=True, slots=True)
class UsvResult:
    """What the USV half produced: the estimate (merged frame, or own frames for robots not merged), the
    keyframes it rests on, every registration tried and the closures kept, and the statistics."""

    usv: str
    estimate: dict[str, Trajectory]
    merged: frozenset[str]
    usv_keyframes: list[UsvKeyframe]
    auv_keyframes: dict[str, list[AuvKeyframe]]
    attempts: list[Attempt]
    kept: dict[str, list[Attempt]]
    kept_attempts: frozenset[Attempt]  # every segment's kept closures, for membership tests
    gated: dict[str, int]
    scans: int
    chains: ChainStats
    closer: CloserStats
    scheduler: SchedulerStats  # the USV-AUV closer's queue
    frames: FrameStats
    frames_pending: int
    timings_ms: dict[str, list[float]]
    held_bytes: dict[str, int] = field(default_factory=dict)
    factor_count: int = 0
    merges: dict[str, int] = field(default_factory=dict)  # per robot: times it joined the merged frame
    unmerges: dict[str, int] = field(default_factory=dict)  # ... and left it
    dvl_scales: dict[str, float] = field(default_factory=dict)  # merged AUV segments' DVL scales (graph.dvl_scale)
    inter_auv_attempts: list[Attempt] = field(default_factory=list)  # sonar-to-sonar registrations tried (usv.inter_auv)
    inter_auv_kept: frozenset[Attempt] = frozenset()
    revisit_attempts: list[Attempt] = field(default_factory=list)  # registrations of each robot with itself
    revisit_kept: frozenset[Attempt] = frozenset()  # ... kept by its PCM (solved in its frame, merged or not)
    registration_cost_ms: float = 0.0  # charged to the budget by every closer

    def revisits(self, robot: str) -> int:
        """Closures of the robot (or AUV segment) with itself that its PCM kept (usv.*_revisits)."""
        return sum(1 for a in self.revisit_kept if a.source.robot == robot)

    def inter_auv(self, robot: str) -> int:
        """Closures of the AUV segment with other segments that their PCM kept (usv.inter_auv)."""
        return sum(1 for a in self.inter_auv_kept if robot in (a.source.robot, a.target.robot))


class FrontEnd(Protocol):
    """What the USV half needs of its LiDAR front end (``LidarFrontEnd``, or a replay's child running it): the
    keyframes each unit completes and those left at the end, every keyframe so far, the scans assembled, the
    timings the USV half keeps (its own stages too) and the bytes held."""

    keyframes: list[UsvKeyframe]
    scans: int
    timings: Timings

    def feed(self, msg: RawMessage) -> list[UsvKeyframe]: ...

    def finish(self) -> list[UsvKeyframe]: ...

    def held_bytes(self) -> dict[str, int]: ...


class UsvPipeline:
    """``process(RawMessage)`` for the USV's own sensors and ``/<usv>/modem/rx`` frames; ``finish()``, ``result()``.

    Inline (replay: deterministic), every keyframe is matched and the graph updated before ``process`` returns.
    With ``background`` (live), the LiDAR front end runs in the caller's thread and the AUV chains, loop closure
    and graph in a worker (onboard_usv.worker), so a slow registration never holds up the sensor loop; a closure
    found late is added late. Either way the latency from a keyframe's arrival to its inclusion in the graph
    is measured (``keyframe_latency`` timings). ``front_end``: the LiDAR front end when it runs elsewhere (a
    replay's child process, tools.lidar_process); its timings are the USV half's.
    """

    def __init__(
        self,
        robot: str,
        info: RobotInfo,
        cfg: UsvConfig,
        frame_cfg: FrameConfig,
        auv_ids: Mapping[int, str],
        *,
        background: bool = False,
        front_end: FrontEnd | None = None,
    ) -> None:
        self.robot = robot
        self.cfg = cfg
        self.timings = Timings() if front_end is None else front_end.timings
        self._lock = threading.Lock()  # the worker's graph updates vs result() from another thread
        self._worker: Worker[tuple[float, UsvKeyframe | RawMessage]] | None = (
            Worker(self._handle, cfg.backend_queue, f"{robot}-loop-closure") if background else None
        )
        self.graph = MergedGraph(cfg.graph, anchor=robot)
        self.lidar: FrontEnd = LidarFrontEnd(robot, info, cfg, self.timings) if front_end is None else front_end
        self.auvs = AuvChains(robot, cfg, frame_cfg, auv_ids)
        self.budget = RegistrationBudget(cfg.registration)  # every closer's registrations together
        self.closer = LoopCloser(robot, cfg, self.graph, self._submap, self.timings, budget=self.budget)
        self.revisits: dict[str, LoopCloser] = {}  # per AUV segment (usv.auv_revisits): closures within it
        self.usv_revisits = (  # the USV's own (usv.usv_revisits)
            LoopCloser.revisits(robot, cfg, self.graph, self._submap, self.timings, sonar=False, budget=self.budget)
            if cfg.usv_revisits
            else None
        )
        self.between: dict[str, LoopCloser] = {}  # per AUV segment (usv.inter_auv): closures with the later ones
        for seg in self.auvs.chains:
            self._add_segment(seg)

    def _add_segment(self, segment: str) -> None:
        self.closer.add_robot(segment)
        if self.cfg.auv_revisits:
            self.revisits[segment] = LoopCloser.revisits(
                segment, self.cfg, self.graph, self._submap, self.timings, budget=self.budget
            )
        if self.cfg.inter_auv:
            for closer in self.between.values():
                closer.add_robot(segment)
            self.between[segment] = LoopCloser.between_auvs(
                segment, self.cfg, self.graph, self._submap, self.timings, budget=self.budget
            )

    def _submap(self, robot: str, pos: int) -> Submap:
        return self.lidar.keyframes[pos].submap if robot == self.robot else self.auvs.submap(robot, pos)

    def process(self, msg: RawMessage) -> list[RawMessage]:
        """Consume one unit of the USV; the USV sends nothing back (the AUVs never hear it)."""
        if msg.channel == MODEM_RX:
            self._submit(msg)
        else:
            for kf in self.lidar.feed(msg):
                self._submit(kf)
        return []

    def finish(self) -> None:
        """End of input: decode buffered packets, wait for loop closure, count messages still missing fragments,
        solve once more."""
        for kf in self.lidar.finish():
            self._submit(kf)
        if self._worker is not None:
            self._worker.close()
            self.timings.ms.setdefault("backend_queue_waits", []).append(float(self._worker.waited))
        self.auvs.finish()
        self._update()

    def _submit(self, item: UsvKeyframe | RawMessage) -> None:
        if self._worker is None:
            self._handle((time.perf_counter(), item))
        else:
            self._worker.put((time.perf_counter(), item))

    def _handle(self, arrival: tuple[float, UsvKeyframe | RawMessage]) -> None:
        with self._lock:
            self._handle_locked(arrival)

    def _handle_locked(self, arrival: tuple[float, UsvKeyframe | RawMessage]) -> None:
        t0, item = arrival
        if isinstance(item, UsvKeyframe):
            self._usv_keyframe(item)
        else:
            for u in self.auvs.feed(item.data, item.log_time * 1e-9):
                self._auv_keyframe(u.segment, u.pos, u.keyframe, item.log_time * 1e-9)
                self.timings.add("keyframe_latency", (time.perf_counter() - t0) * 1e3)
            return
        self.timings.add("keyframe_latency", (time.perf_counter() - t0) * 1e3)

    def _usv_keyframe(self, kf: UsvKeyframe) -> None:
        self.graph.add_usv_keyframe(kf.index, kf.stamp, kf.odom, kf.step_sigmas)
        window = self.lidar.keyframes[max(0, kf.index - self.cfg.submaps.lidar_window) : kf.index + 1]
        k, offset = window_anchor([w.odom for w in window], self.cfg.submaps.closure_anchor)
        place = Place(self.robot, kf.index, kf.stamp, kf.heading, window[k].index, offset)
        if self.usv_revisits is not None:
            self.usv_revisits.add_source(place, kf.stamp)
        self._serve_revisits(kf.stamp)
        self.closer.add_target(place, kf.stamp)
        self._update()

    def _auv_keyframe(self, segment: str, pos: int, kf: AuvKeyframe, now_s: float) -> None:
        """An AUV keyframe (at chain position ``pos`` of its segment) that arrived at ``now_s`` (the USV's clock; the
        keyframe's stamp is the AUV's)."""
        if segment not in self.closer.places:
            self._add_segment(segment)
        self.graph.add_auv_keyframe(segment, kf.index, kf.stamp, kf.own, kf.covariance)
        window = self.auvs.window(segment, pos)
        k, offset = window_anchor([w.own for w in window], self.cfg.submaps.closure_anchor)
        place = Place(segment, kf.index, kf.stamp, kf.own[2], window[k].index, offset)
        if segment in self.revisits:
            self.revisits[segment].add_source(place, now_s)
        self._serve_revisits(now_s)
        self.closer.add_source(place, now_s)
        if segment in self.between:
            self.between[segment].add_target(place, now_s)
            for other, closer in self.between.items():
                if other != segment and segment in closer.places:
                    closer.add_source(place, now_s)
        self._update()

    def _update(self) -> None:
        with self.timings.time("graph_update"):
            self.graph.update()

    def _serve_revisits(self, now_s: float) -> None:
        """One budget for every closer: each robot's revisits (guided, a few ms each, most of them kept) take what it
        releases first at a keyframe of any robot; the search between robots spends the rest. (Served only at its own
        keyframes, an AUV's revisits would find the budget spent by the searches run at the USV's keyframes in
        between, and wait until they are dropped.)"""
        for closer in self._self_closers():
            closer.run_due(now_s)

    def _self_closers(self) -> list[LoopCloser]:
        return [*self.revisits.values(), *([] if self.usv_revisits is None else [self.usv_revisits])]

    def held_bytes(self) -> dict[str, int]:
        """Bytes of point data the USV holds, by store: what grows with the keyframes besides the graph."""
        return {**self.lidar.held_bytes(), **self.auvs.held_bytes()}

    def result(self) -> UsvResult:
        """The state so far (safe to call while a background worker runs: it waits for the item in hand)."""
        with self._lock:
            return self._result()

    def _result(self) -> UsvResult:
        segments = list(self.auvs.chains)
        return UsvResult(
            usv=self.robot,
            estimate=self.graph.estimate(),
            merged=frozenset(r for r in [self.robot, *segments] if self.graph.is_merged(r)),
            usv_keyframes=list(self.lidar.keyframes),
            auv_keyframes={s: list(c) for s, c in self.auvs.chains.items()},
            attempts=list(self.closer.attempts),
            kept={s: self.closer.kept.get(s, []) for s in segments},
            kept_attempts=frozenset(a for s in segments for a in self.closer.kept.get(s, [])),
            gated={s: len(self.closer.gated.get(s, [])) for s in segments},
            scans=self.lidar.scans,
            chains=self.auvs.stats,
            closer=self.closer.stats,
            scheduler=self.closer.scheduler.stats,
            frames=self.auvs.reassembler.stats,
            frames_pending=self.auvs.reassembler.pending,
            timings_ms={k: list(v) for k, v in self.timings.ms.items()},
            held_bytes=self.held_bytes(),
            factor_count=self.graph.factor_count(),
            merges=dict(self.graph.merges),
            unmerges=dict(self.graph.unmerges),
            dvl_scales={s: v for s in segments if (v := self.graph.dvl_scale(s)) is not None},
            inter_auv_attempts=[a for c in self.between.values() for a in c.attempts],
            revisit_attempts=[a for c in self._self_closers() for a in c.attempts],
            revisit_kept=frozenset(a for c in self._self_closers() for kept in c.kept.values() for a in kept),
            inter_auv_kept=frozenset(a for c in self.between.values() for kept in c.kept.values() for a in kept),
            registration_cost_ms=self.budget.charged_ms,
        )
