"""A replay's AUV halves in a child process, beside the USV half.

The AUV halves depend on their own recordings only: nothing the USV does reaches them. A child process reads
the AUVs' topics from the same files, runs each ``AuvPipeline`` on them in the order of the reference clock, and
streams back what the USV's side of the run needs, in that order: the modem frames each AUV sent and the ground
truth its stream passed (the simulated channel's ranges). Each frame carries the key of the AUV unit that sent
it, (reference time s, robot's stream number), each pose that of the unit after which it was read
(tools.merge_order), so the parent merges them with the USV's units exactly where the single-process run would
have produced them: the same frames reach the same channel at the same times, with the
same truth read, and the results are the same. At the end the child hands back its finished pipelines (their
keyframes, trajectories and statistics feed the outputs) and the span of the AUV units it ran. What the child
logs (at the parent's level) is handed to the parent's loggers, so it is printed, or captured, as the parent's.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from onboard_auv.pipeline import AuvPipeline
from tools.child_stream import ChildStream, Emit
from tools.clocks import ClockModel
from tools.config import WaterlineConfig
from tools.merge_order import Item, UnitSpan, every_topic, keyed_with_truth, robot_streams

PROCESS_NAME = "waterline-auv-halves"


def _run(
    emit: Emit,
    paths: list[Path],
    cfg: WaterlineConfig,
    ids: dict[str, int],
    truth: bool,
    keep: Callable[[RawMessage], bool] | None,
) -> tuple[dict[str, AuvPipeline], UnitSpan]:
    """The child's work: every AUV's units that ``keep`` keeps (all without it) through its pipeline, each frame
    sent as a unit item and (with ``truth``) each ground-truth pose passed as a truth item; then the pipelines and
    the span."""
    src = ReplaySource(paths, follow_s=cfg.replay.follow_s)
    clocks = ClockModel.from_files(src.files)
    streams = {r: k for r, k in robot_streams(src).items() if r in ids}
    pipes = {r: AuvPipeline(r, ids[r], src.info, cfg.auv, cfg.frames) for r in ids}
    span = UnitSpan()
    for kind, key, x in keyed_with_truth(src, clocks, streams, every_topic, truth=truth):
        if kind == "truth":
            emit((kind, key, x))
        elif keep is None or keep(x):
            for out in pipes[x.robot].process(x):
                emit(("unit", key, out))
            span = span.counted(key)
    for p in pipes.values():
        p.finish()
    return pipes, span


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
        self.child = ChildStream(
            _run, ([Path(p) for p in paths], cfg, dict(ids), truth, keep), name=PROCESS_NAME, what="the AUV halves"
        )
        self.robots = frozenset(ids)
        self.pipes: dict[str, AuvPipeline] = {}
        self.span = UnitSpan()

    def items(self) -> Iterator[Item]:
        """Every item the AUV halves produced, in order; raises WaterlineError if the child failed."""
        yield from self.child.items()
        self.pipes, self.span = self.child.result

    def close(self) -> None:
        """Stop the child (at once if the run ended early) and reap it."""
        self.child.close()
