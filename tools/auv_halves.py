"""A replay's AUV halves in a child process, beside the USV half.

The AUV halves depend on their own recordings only: nothing the USV does reaches them. A child process reads
the AUVs' topics from the same files, runs each ``AuvPipeline`` on them in the order of the reference clock, and
streams back what the USV's side of the run needs, in that order: the modem frames each AUV sent and the ground
truth its stream passed (the simulated channel's ranges). Each item carries the key of the AUV unit that caused
it, (reference time s, robot's stream number), so the parent merges them with the USV's units exactly where the
single-process run would have produced them: the same frames reach the same channel at the same times, with the
same truth read, and the results are the same. At the end the child hands back its finished pipelines (their
keyframes, trajectories and statistics feed the outputs) and the span of the AUV units it ran. What the child
logs (at the parent's level) is handed to the parent's loggers, so it is printed, or captured, as the parent's.
"""

from __future__ import annotations

import heapq
import logging
import logging.handlers
import multiprocessing
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from queue import Empty
from typing import Any

from drivers.replay import GroundTruthPose, ReplaySource, RobotTopics
from drivers.source import RawMessage
from drivers.topics import split_topic
from onboard_auv.pipeline import AuvPipeline
from protocol.errors import WaterlineError
from tools.clocks import ClockModel
from tools.config import WaterlineConfig
from tools.run_loop import RunStats

Key = tuple[float, int]  # (reference time s, the robot's stream number): the replay's merge order
# ("frame", key, RawMessage) | ("truth", key, (robot, GroundTruthPose))
Item = tuple[str, Key, Any]
PROCESS_NAME = "waterline-auv-halves"
_BATCH = 256  # items per message from the child
_QUEUE_BATCHES = 64  # batches the child may run ahead of the parent
_POLL_S = 1.0  # how often a parent waiting for a batch checks that the child is alive


@dataclass(frozen=True, slots=True)
class AuvSpan:
    """The AUV units the child ran: how many, and the first and last of them on the reference clock (ns)."""

    units: int
    first_ns: int | None
    last_ns: int | None

    def joined(self, stats: RunStats, *, frames: int) -> RunStats:
        """The run's statistics with these units in place of the ``frames`` the run loop took as units."""
        ends = [t for t in (stats.first_ns, stats.last_ns, self.first_ns, self.last_ns) if t is not None]
        return RunStats(stats.units - frames + self.units, min(ends) if ends else None, max(ends) if ends else None, stats.wall_s)


def robot_streams(src: ReplaySource) -> dict[str, int]:
    """Each robot's stream number, its rank among the recordings' robots (those of ``waterline.robots`` and those
    with topics so far): the replay's merge order."""
    robots = set(src.info.roles) | {split_topic(t)[0] for t in src.recorded_topics()}
    return {robot: k for k, robot in enumerate(sorted(robots))}


def keyed_units(src: ReplaySource, clocks: ClockModel, streams: Mapping[str, int]) -> Iterator[tuple[Key, RawMessage]]:
    """The robots' units (every topic of each, those a growing file defines later included) merged on the
    reference clock, each keyed; each robot's units stay in their own order."""

    def stream(robot: str, k: int) -> Iterator[tuple[Key, RawMessage]]:
        for m in src.select(RobotTopics(frozenset([robot]))):
            yield (clocks.to_reference(robot, m.log_time * 1e-9), k), m

    yield from heapq.merge(*(stream(r, k) for r, k in streams.items()), key=lambda e: e[0])


class _LogToParent(logging.handlers.QueueHandler):
    """Each record, made picklable (its message formatted), onto the child's queue as a ("log", record) item."""

    def enqueue(self, record: logging.LogRecord) -> None:
        self.queue.put(("log", record))


def _child(
    paths: list[Path],
    cfg: WaterlineConfig,
    ids: dict[str, int],
    truth: bool,
    keep: Callable[[RawMessage], bool] | None,
    log_level: int,
    queue: Any,
) -> None:
    """The child's whole run: every AUV's units that ``keep`` keeps (all without it) through its pipeline, items
    back in batches (the truth only with ``truth``), then the pipelines; its log records from ``log_level`` up go
    to the parent as they come."""
    root = logging.getLogger()
    root.handlers[:] = [_LogToParent(queue)]
    root.setLevel(log_level)
    try:
        src = ReplaySource(paths, follow_s=cfg.replay.follow_s)
        clocks = ClockModel.from_files(src.files)
        pending: dict[str, list[GroundTruthPose]] = {}
        if truth:
            src.truth = lambda robot, pose: pending.setdefault(robot, []).append(pose)
        streams = {r: k for r, k in robot_streams(src).items() if r in ids}
        pipes = {r: AuvPipeline(r, ids[r], src.info, cfg.auv, cfg.frames) for r in ids}
        batch: list[Item] = []
        units, first, last = 0, None, None
        for key, m in keyed_units(src, clocks, streams):
            if keep is not None and not keep(m):
                continue
            # the truth this robot's stream passed before this unit: what the channel's range for its frames reads
            batch += [("truth", key, (m.robot, pose)) for pose in pending.pop(m.robot, [])]
            batch += [("frame", key, out) for out in pipes[m.robot].process(m)]
            t_ns = int(round(key[0] * 1e9))
            units, first, last = units + 1, t_ns if first is None else first, t_ns
            if len(batch) >= _BATCH:
                queue.put(("items", batch))
                batch = []
        for p in pipes.values():
            p.finish()
        queue.put(("items", batch))
        queue.put(("done", (pipes, AuvSpan(units, first, last))))
    except BaseException:  # noqa: BLE001 - the parent reports it; the child has no one else to tell
        queue.put(("error", traceback.format_exc()))


class AuvHalves:
    """The child process of one replay: ``items()`` in the replay's merge order, then ``pipes`` and ``span``."""

    def __init__(
        self,
        paths: Sequence[Path],
        cfg: WaterlineConfig,
        ids: Mapping[str, int],
        *,
        truth: bool,
        keep: Callable[[RawMessage], bool] | None = None,
    ) -> None:
        """``keep``: which recorded units the replay runs, the parent's own rule (picklable: the child gets it)."""
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no state of the parent's threads or BLAS
        self._queue = ctx.Queue(maxsize=_QUEUE_BATCHES)
        self._proc = ctx.Process(
            target=_child,
            args=(
                [Path(p) for p in paths],
                cfg,
                dict(ids),
                truth,
                keep,
                logging.getLogger().getEffectiveLevel(),
                self._queue,
            ),
            name=PROCESS_NAME,
        )
        self._proc.start()
        self.robots = frozenset(ids)
        self.pipes: dict[str, AuvPipeline] = {}
        self.span = AuvSpan(0, None, None)

    def _get(self) -> tuple[str, Any]:
        """The child's next batch or result; its log records meanwhile go to the parent's loggers."""
        while True:
            try:
                msg: tuple[str, Any] = self._queue.get(timeout=_POLL_S)
                if msg[0] == "log":
                    logging.getLogger(msg[1].name).handle(msg[1])
                    continue
                return msg
            except Empty as err:
                if not self._proc.is_alive():
                    raise WaterlineError(
                        f"the AUV halves' process ended without a result (exit code {self._proc.exitcode}); a script "
                        "that starts a replay needs an `if __name__ == '__main__':` guard (the process is spawned: "
                        "it imports the script again), or set replay.auv_halves: inline"
                    ) from err

    def items(self) -> Iterator[Item]:
        """Every item the AUV halves produced, in order; raises WaterlineError if the child failed."""
        while True:
            kind, payload = self._get()
            if kind == "items":
                yield from payload
            elif kind == "done":
                self.pipes, self.span = payload
                return
            else:
                raise WaterlineError(f"the AUV halves failed in their process:\n{payload}")

    def close(self) -> None:
        """Stop the child (at once if the run ended early) and reap it."""
        if self._proc.is_alive():
            self._proc.join(timeout=5.0 if self.pipes else 0.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        self._queue.close()
