"""Replay a mission from recordings: every AUV half and the USV half, the acoustic link recorded or simulated.

Messages from all files are merged in time and driven through the one run loop (tools.run_loop): by log time
when the robots share a clock, else on the reference clock of the recordings' ``waterline.clock_offsets`` (each
robot stamps with its own clock; the offsets, simulation only, serve the link simulation, never the estimator).
Each AUV's units go to its ``AuvPipeline``: for recordings with robot clocks in a child process by default
(``replay.auv_halves``, tools.auv_halves), whose frames join the merge where the AUV's units would have been;
the USV's LiDAR front end likewise runs in a child of its own (``replay.lidar_front_end``, tools.lidar_process),
whose keyframes join the merge where the packet that completed each would have been. The results are those of
one process (tools.merge_order). The USV hears the link one of two ways (``link``):

- ``recorded``: the ``/<usv>/modem/rx`` frames in the files (a USV's own field or live recording) reach the
  ``UsvPipeline`` at their log times, as they were heard; what the AUV halves send here goes nowhere;
- ``simulated``: recorded modem frames are left out and the frames the AUV halves send cross a simulated
  acoustic channel that all AUVs share in TDMA slots (``replay.link``: bit rate, slots, range delay and loss,
  duplication, reordering, bit flips; tools.link.SharedChannel), reaching the USV as ``/<usv>/modem/rx`` at
  their arrival time in its clock;
- ``auto``: ``recorded`` when the files hold ``/<usv>/modem/rx``, else ``simulated``.

Ground truth serves the simulated channel only: where the recordings carry it (simulated missions), read in the
same pass as the units, each frame travels the true AUV-USV range (propagation delay and range loss); without it,
``replay.link.latency_s``. The estimator never sees it. The growing estimate is published every
``outputs.snapshot_s`` into ``results.mcap`` and, with a view, to a live Foxglove WebSocket.
"""

from __future__ import annotations

import bisect
import functools
import heapq
import logging
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Literal, cast

import numpy as np

from drivers.replay import GroundTruthPose, McapFile, ReplaySource, RobotTopics
from drivers.source import RawMessage
from drivers.topics import MODEM_RX, MODEM_TX, robot_topic
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.pipeline import UsvPipeline
from protocol.errors import WaterlineError
from tools.auv_halves import AuvHalves
from tools.clocks import CLOCK_OFFSETS_METADATA, ClockModel
from tools.config import WaterlineConfig
from tools.lidar_process import LidarFrontEndProcess
from tools.link import SharedChannel
from tools.merge_order import Key, every_topic, keyed_units, robot_streams
from tools.results_mcap import MessageOut, ResultsMcap, SnapshotPublisher, Snapshots
from tools.run_loop import Pipeline, run
from tools.run_outputs import LinkSource, ReplayResult, write_outputs
from tools.team import robot_ids

log = logging.getLogger(__name__)
Progress = Callable[[float], None]
LinkChoice = Literal["auto", "recorded", "simulated"]


def mission_duration(paths: Sequence[Path]) -> float:
    """Seconds between the first and last message of the recordings (0 when no summary tells)."""
    from mcap.reader import make_reader

    starts, ends = [], []
    for p in paths:
        try:
            with open(p, "rb") as f:
                st = make_reader(f).get_summary().statistics  # type: ignore[union-attr]
            starts.append(st.message_start_time)
            ends.append(st.message_end_time)
        except Exception:  # noqa: BLE001 - a truncated file has no summary; the bar just has no total
            continue
    return (max(ends) - min(starts)) * 1e-9 if starts else 0.0


RangeAt = Callable[[str, float], "float | None"]  # (AUV, reference time s) -> range to the USV (m), or unknown


class TruthRanges:
    """Ranges between each AUV and the USV from the recordings' ground truth as the replay reads it: ``add`` is the
    replay source's truth sink (each robot's poses, stamped in its own clock, put on the reference clock by
    ``clocks``), so the truth costs no pass of its own over the files. A range is interpolated between the last
    ``keep`` poses read of each robot, the newest held beyond them: the frames it times are sent at the replay's
    present, within a truth period of the newest pose. None for a robot without truth (yet)."""

    def __init__(self, usv: str, clocks: ClockModel | None, keep: int = 64) -> None:
        self._usv = usv
        self._clocks = clocks
        self._keep = keep
        self._t: dict[str, deque[float]] = {}
        self._xyz: dict[str, deque[tuple[float, float, float]]] = {}

    def add(self, robot: str, pose: GroundTruthPose) -> None:
        t = pose.t_ns * 1e-9 if self._clocks is None else self._clocks.to_reference(robot, pose.t_ns * 1e-9)
        self._t.setdefault(robot, deque(maxlen=self._keep)).append(t)
        self._xyz.setdefault(robot, deque(maxlen=self._keep)).append(pose.xyz)

    def _at(self, robot: str, t_s: float) -> np.ndarray:
        t, xyz = self._t[robot], self._xyz[robot]
        i = bisect.bisect_right(t, t_s)
        if i in (0, len(t)):
            return np.array(xyz[min(i, len(t) - 1)])
        w = (t_s - t[i - 1]) / (t[i] - t[i - 1])
        return (1.0 - w) * np.array(xyz[i - 1]) + w * np.array(xyz[i])

    def __call__(self, robot: str, t_ref_s: float) -> float | None:
        if robot not in self._t or self._usv not in self._t:
            return None
        return float(np.linalg.norm(self._at(robot, t_ref_s) - self._at(self._usv, t_ref_s)))


class SimulatedChannel:
    """A ``Sink`` of the AUVs' ``modem/tx`` frames: one shared acoustic channel (tools.link.SharedChannel) that
    delivers them to the USV later as ``modem/rx``, stamped in the USV's clock. Each robot stamps with its own
    clock; ``clocks`` (the recordings' ``waterline.clock_offsets``, simulation only) puts the frames on the
    channel's reference clock and back; ``ranges`` (simulation only) gives each frame its AUV-USV range. The
    estimator never sees either."""

    def __init__(self, usv: str, channel: SharedChannel, clocks: ClockModel | None, ranges: RangeAt | None = None) -> None:
        self.usv = usv
        self.channel = channel
        self.clocks = clocks
        self.ranges = ranges
        self._rx_topic = robot_topic(usv, MODEM_RX)

    def _reference_s(self, robot: str, t_ns: int) -> float:
        return t_ns * 1e-9 if self.clocks is None else self.clocks.to_reference(robot, t_ns * 1e-9)

    def write(self, msg: RawMessage) -> None:
        if msg.channel == MODEM_TX and msg.robot in self.channel.stats:
            t = self._reference_s(msg.robot, msg.log_time)
            self.channel.send(msg.robot, msg.data, t, None if self.ranges is None else self.ranges(msg.robot, t))

    def due(self, t_ref_ns: int | None) -> list[RawMessage]:
        t = float("inf") if t_ref_ns is None else t_ref_ns * 1e-9
        out = []
        for t_arr, _robot, frame in self.channel.deliver_until(t):
            t_usv = t_arr if self.clocks is None else self.clocks.to_robot(self.usv, t_arr)
            out.append(RawMessage(self._rx_topic, frame, int(round(t_usv * 1e9))))
        return out

    def close(self) -> None:
        pass


def clock_model(files: Sequence[McapFile]) -> ClockModel | None:
    """The robots' clocks of recordings that carry ``waterline.clock_offsets``, complete or truncated (None: one
    clock for all)."""
    return ClockModel.from_files(files) if any(CLOCK_OFFSETS_METADATA in f.metadata for f in files) else None


def _in_reference_order(
    src: ReplaySource,
    clocks: ClockModel,
    keep: Callable[[RawMessage], bool],
    children: Sequence[AuvHalves | LidarFrontEndProcess] = (),
    usv_topics: tuple[str, Sequence[str]] | None = None,
) -> Iterator[RawMessage]:
    """The recordings' units merged on the reference clock (those ``keep`` keeps): each robot's units stay in their
    own order. The children's items join the merge at their keys (tools.merge_order): the AUV halves' frames and
    the LiDAR front end's keyframes as units, the truth their streams passed to ``src.truth``. The robots a child
    runs are not read here; with ``usv_topics`` (the USV, its topics left to read here: none, or its received
    frames) the USV is read for those only."""
    halves = {r for c in children if isinstance(c, AuvHalves) for r in c.robots}
    streams = {r: k for r, k in robot_streams(src).items() if r not in halves}
    if usv_topics is not None and not usv_topics[1]:
        del streams[usv_topics[0]]

    def topics(robot: str) -> Iterable[str] | RobotTopics:
        return usv_topics[1] if usv_topics is not None and robot == usv_topics[0] else every_topic(robot)

    merged: list[Iterator[tuple[Key, str, object]]] = [
        ((key, "unit", m) for key, m in keyed_units(src, clocks, streams, topics) if keep(m))
    ]
    merged += [((key, kind, payload) for kind, key, payload in c.items()) for c in children]
    for _, kind, payload in heapq.merge(*merged, key=lambda e: e[0]):
        if kind != "truth":
            yield cast(RawMessage, payload)
        elif src.truth is not None:
            src.truth(*cast(tuple[str, GroundTruthPose], payload))


def link_source(src: ReplaySource, usv: str, choice: LinkChoice) -> LinkSource:
    """Which link the USV hears: ``recorded`` needs ``/<usv>/modem/rx`` in the files (of a file still being
    written, in what is written when the replay starts)."""
    has_rx = robot_topic(usv, MODEM_RX) in src.recorded_topics()
    if choice == "recorded" and not has_rx:
        raise WaterlineError(f"--link recorded: the recordings hold no {robot_topic(usv, MODEM_RX)} frames")
    return "recorded" if choice == "recorded" or (choice == "auto" and has_rx) else "simulated"


def _replayed(m: RawMessage, usv: str, source: LinkSource) -> bool:
    """Which recorded units a replay runs: sensors always; the USV's received frames only when the link is the
    recorded one."""
    return not (m.channel == MODEM_TX or (m.channel == MODEM_RX and (source == "simulated" or m.robot != usv)))


def run_replay(
    paths: Sequence[Path],
    out_dir: Path,
    cfg: WaterlineConfig,
    progress: Progress | None = None,
    *,
    link: LinkChoice = "auto",
    view: Sequence[MessageOut] = (),
) -> ReplayResult:
    """Run the whole mission and write the results under ``out_dir``; ``view``: live outputs of the snapshots."""
    src = ReplaySource(paths, follow_s=cfg.replay.follow_s)
    usvs = src.info.robots("usv")
    if len(usvs) != 1:
        raise WaterlineError(f"a replay needs exactly one USV in waterline.robots, found {usvs or 'none'}")
    usv = usvs[0]
    source = link_source(src, usv, link)
    log.info(
        "%s: link %s (%s)",
        usv,
        source,
        "modem frames as recorded" if source == "recorded" else "simulated from the AUV recordings",
    )
    auvs = src.info.robots("auv")
    team = sorted(set(auvs) | set(cfg.team.robot_ids))
    if source == "recorded" and not team:
        raise WaterlineError("--link recorded: no AUV named in waterline.robots or team.robot_ids to attribute the frames to")
    ids = robot_ids(team, cfg.team.robot_ids)
    keep = functools.partial(_replayed, usv=usv, source=source)
    clocks = clock_model(src.files)
    halves = (
        AuvHalves(paths, cfg, {r: ids[r] for r in auvs}, truth=source == "simulated", keep=keep)
        if auvs and clocks is not None and cfg.replay.auv_halves == "process"
        else None
    )
    lidar = (
        LidarFrontEndProcess(list(paths), usv, cfg, robot_streams(src)[usv], truth=source == "simulated")
        if clocks is not None and cfg.replay.lidar_front_end == "process"
        else None
    )
    auv_pipes = {} if halves is not None else {r: AuvPipeline(r, ids[r], src.info, cfg.auv, cfg.frames) for r in auvs}
    usv_pipe = UsvPipeline(usv, src.info, cfg.usv, cfg.frames, {i: r for r, i in ids.items()}, front_end=lidar)
    rng = np.random.default_rng(cfg.replay.seed)
    ranges = TruthRanges(usv, clocks)
    links = (
        SimulatedChannel(usv, SharedChannel(cfg.replay.link, auvs, rng), clocks, ranges)
        if source == "simulated" and auvs
        else None
    )
    if links is not None:
        src.truth = ranges.add

    def link_stats() -> dict[str, dict[str, float]]:
        return links.channel.as_dict() if links is not None else {}

    out_dir.mkdir(parents=True, exist_ok=True)
    publisher = SnapshotPublisher(src.info, cfg.outputs, [ResultsMcap(out_dir / "results.mcap"), *view])
    snaps = Snapshots(usv, usv_pipe.result, publisher, link_stats)
    pipelines: dict[str, Pipeline] = {usv: usv_pipe, **auv_pipes}

    try:
        units: Iterable[RawMessage]
        if clocks is None:
            units = (m for m in src if keep(m))
        else:
            children = [c for c in (halves, lidar) if c is not None]
            # with the LiDAR front end elsewhere, the USV half reads the USV's received frames only, when it hears them
            rest = None if lidar is None else (usv, [robot_topic(usv, MODEM_RX)] if source == "recorded" else [])
            units = _in_reference_order(src, clocks, keep, children, rest)
        reference = None if clocks is None else (lambda m: int(round(clocks.to_reference(m.robot, m.log_time * 1e-9) * 1e9)))
        stats = run(units, pipelines, [snaps] if links is None else [links, snaps], progress=progress, reference_ns=reference)
    except BaseException:
        publisher.close()
        raise
    finally:
        for child in (halves, lidar):
            if child is not None:
                child.close()
    # the run loop counted the children's items as units, the children the recorded units
    if halves is not None:
        auv_pipes = halves.pipes
        stats = halves.span.joined(stats, replacing=sum(p.stats.frames_sent for p in auv_pipes.values()))
        stats.cpu_s["auv_halves"] = halves.child.cpu_s
    if lidar is not None:
        stats = lidar.span.joined(stats, replacing=lidar.sent)
        stats.cpu_s["lidar_front_end"] = lidar.child.cpu_s
    ran = {r: p for r, p in auv_pipes.items() if p.stats.units}  # AUVs with sensors in the files
    return write_outputs(out_dir, usv_pipe.result(), stats, cfg, ran, link_stats(), snapshots=snaps, link_source=source)
