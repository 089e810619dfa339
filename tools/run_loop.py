"""The one run loop of live and replay: a source's units through the robots' pipelines into the sinks.

Every unit goes to every sink (a recorder keeps it; a modem or a simulated link takes only the frames it
carries) and to the pipeline of its robot; what a pipeline emits (an AUV's ``modem/tx`` frames) goes to every
sink too. Sinks that deliver units later (the simulated acoustic link) are polled before each unit, so a frame
reaches the USV at its arrival time. Units come in the order of one clock: their log time when the robots share
one (live, one robot), or a reference clock that ``reference_ns`` maps each robot's log time to (a replay of
robots with their own clocks).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from drivers.source import RawMessage, Sink

Progress = Callable[[float], None]


class Pipeline(Protocol):
    """One robot's half: consumes its units, emits units of its own (e.g. modem frames)."""

    def process(self, msg: RawMessage) -> Sequence[RawMessage]: ...

    def finish(self) -> None: ...


@runtime_checkable
class Delivering(Protocol):
    """A sink that hands units back later: everything due at or before reference time ``t_ref_ns`` (all of it
    for None)."""

    def due(self, t_ref_ns: int | None) -> list[RawMessage]: ...


@dataclass(slots=True)
class RunStats:
    """Span of the units seen (in the run's clock), the wall time the run took and the CPU seconds of each process
    that ran it (``main``: this process from the first unit on; a replay adds its children's, whole runs)."""

    units: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    wall_s: float = 0.0
    cpu_s: dict[str, float] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return (self.last_ns - self.first_ns) * 1e-9 if self.first_ns is not None and self.last_ns is not None else 0.0

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else 0.0


def run(
    units: Iterable[RawMessage],
    pipelines: Mapping[str, Pipeline],
    sinks: Sequence[Sink] = (),
    *,
    progress: Progress | None = None,
    reference_ns: Callable[[RawMessage], int] | None = None,
) -> RunStats:
    """Drive ``units`` (in the order of ``reference_ns``, by default their log time) through the pipelines (by
    robot) and sinks; finish every pipeline."""
    stats = RunStats()
    delivering = [s for s in sinks if isinstance(s, Delivering)]

    def route(msg: RawMessage) -> None:
        for s in sinks:
            s.write(msg)
        pipe = pipelines.get(msg.robot)
        if pipe is not None:
            for out in pipe.process(msg):
                for s in sinks:
                    s.write(out)

    wall0, cpu0 = time.perf_counter(), time.process_time()
    for msg in units:
        t_ns = msg.log_time if reference_ns is None else reference_ns(msg)
        if stats.first_ns is None:
            stats.first_ns, wall0, cpu0 = t_ns, time.perf_counter(), time.process_time()
        stats.last_ns = t_ns
        stats.units += 1
        for d in delivering:
            for late in d.due(t_ns):
                route(late)
        route(msg)
        if progress is not None:
            progress((t_ns - stats.first_ns) * 1e-9)
    for d in delivering:
        for late in d.due(None):
            route(late)
    for pipe in pipelines.values():
        pipe.finish()
    stats.wall_s = time.perf_counter() - wall0 if stats.first_ns is not None else 0.0
    stats.cpu_s = {"main": time.process_time() - cpu0 if stats.first_ns is not None else 0.0}
    return stats
