"""The order a replay of robots with their own clocks runs their units in, shared by its processes.

Each robot's units form one stream, numbered by the robot's rank among the recordings' robots; units are merged on
the reference clock, each keyed (reference time s, stream number), so every process of a replay (the USV half, the
children running the AUV halves and the LiDAR front end) can place what a unit caused exactly where one process
would have produced it.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.replay import GroundTruthPose, ReplaySource, RobotTopics
from drivers.source import RawMessage
from drivers.topics import split_topic
from tools.clocks import ClockModel
from tools.run_loop import RunStats

Key = tuple[float, int]  # (reference time s, the robot's stream number): the replay's merge order
START: Key = (-math.inf, -1)  # before every unit
# ("unit", key, RawMessage) | ("truth", key, (robot, GroundTruthPose)): what a child of the replay streams back
Item = tuple[str, Key, Any]
Selection = Callable[[str], "Iterable[str] | RobotTopics"]  # a robot's topics to read


def robot_streams(src: ReplaySource) -> dict[str, int]:
    """Each robot's stream number, its rank among the recordings' robots (those of ``waterline.robots`` and those
    with topics so far): the replay's merge order."""
    robots = set(src.info.roles) | {split_topic(t)[0] for t in src.recorded_topics()}
    return {robot: k for k, robot in enumerate(sorted(robots))}


def every_topic(robot: str) -> RobotTopics:
    """Every topic of the robot, those a growing file defines later included."""
    return RobotTopics(frozenset([robot]))


def keyed_units(
    src: ReplaySource, clocks: ClockModel, streams: Mapping[str, int], topics: Selection = every_topic
) -> Iterator[tuple[Key, RawMessage]]:
    """The robots' units (the ``topics`` of each) merged on the reference clock, each keyed; each robot's units stay
    in their own order."""

    def stream(robot: str, k: int) -> Iterator[tuple[Key, RawMessage]]:
        for m in src.select(topics(robot)):
            yield (clocks.to_reference(robot, m.log_time * 1e-9), k), m

    yield from heapq.merge(*(stream(r, k) for r, k in streams.items()), key=lambda e: e[0])


def keyed_with_truth(
    src: ReplaySource, clocks: ClockModel, streams: Mapping[str, int], topics: Selection, *, truth: bool
) -> Iterator[Item]:
    """``keyed_units`` as ("unit", key, unit) items and, with ``truth``, each ground-truth pose the streams pass as
    a ("truth", key, (robot, pose)) item keyed by the unit after which it was read (``START`` before the first): a
    stream is read on to its next unit right after its last one is taken, so that is where one process reading
    these streams would have learnt the pose. Keys never decrease."""
    pending: list[tuple[str, GroundTruthPose]] = []
    if truth:
        src.truth = lambda robot, pose: pending.append((robot, pose))
    last = START
    for key, m in keyed_units(src, clocks, streams, topics):
        yield from (("truth", last, p) for p in pending)
        pending.clear()
        yield "unit", key, m
        last = key
    yield from (("truth", last, p) for p in pending)


@dataclass(frozen=True, slots=True)
class UnitSpan:
    """The units a child of the replay ran: how many, and the first and last of them on the reference clock (ns)."""

    units: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    def counted(self, key: Key) -> UnitSpan:
        """The span with one more unit, at ``key``."""
        t_ns = int(round(key[0] * 1e9))
        return UnitSpan(self.units + 1, t_ns if self.first_ns is None else self.first_ns, t_ns)

    def joined(self, stats: RunStats, *, replacing: int) -> RunStats:
        """The run's statistics with these units in place of the ``replacing`` items of the child the run loop took
        as units."""
        ends = [t for t in (stats.first_ns, stats.last_ns, self.first_ns, self.last_ns) if t is not None]
        return RunStats(
            stats.units - replacing + self.units,
            min(ends) if ends else None,
            max(ends) if ends else None,
            stats.wall_s,
            dict(stats.cpu_s),
        )
