"""Replay a mission from raw recordings: every AUV half and the USV half, with the acoustic link simulated.

Messages from all files are merged by log time and driven through the one run loop (tools.run_loop). Each AUV's
units go to its ``AuvPipeline``; the frames it sends cross a simulated ``AcousticLink`` (bandwidth, latency,
loss, duplication, reordering, bit flips) and reach the ``UsvPipeline`` as ``/<usv>/modem/rx`` at their arrival
time. Modem frames recorded in the files (from a live run) are not replayed: the link is simulated afresh.
Ground truth is never read here.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from drivers.replay import ReplaySource
from drivers.source import RawMessage
from drivers.topics import MODEM_RX, MODEM_TX, robot_topic
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.pipeline import UsvPipeline
from protocol.errors import WaterlineError
from tools.config import WaterlineConfig
from tools.link import AcousticLink
from tools.run_loop import Pipeline, run
from tools.run_outputs import ReplayResult, write_outputs
from tools.team import robot_ids

log = logging.getLogger(__name__)
Progress = Callable[[float], None]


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


class SimulatedLinks:
    """A ``Sink`` of the AUVs' ``modem/tx`` frames that delivers them to the USV later as ``modem/rx``."""

    def __init__(self, usv: str, links: dict[str, AcousticLink]) -> None:
        self.links = links
        self._rx_topic = robot_topic(usv, MODEM_RX)

    def write(self, msg: RawMessage) -> None:
        if msg.channel == MODEM_TX and msg.robot in self.links:
            self.links[msg.robot].send(msg.data, msg.log_time * 1e-9)

    def due(self, t_ns: int | None) -> list[RawMessage]:
        t = float("inf") if t_ns is None else t_ns * 1e-9
        return [RawMessage(self._rx_topic, frame, int(round(t_arr * 1e9))) for link in self.links.values() for t_arr, frame in link.deliver_until(t)]

    def close(self) -> None:
        pass


def _raw_units(src: ReplaySource) -> Iterator[RawMessage]:
    """The recordings' sensor units; recorded modem frames are left out (the link is simulated)."""
    return (m for m in src if m.channel not in (MODEM_TX, MODEM_RX))


def run_replay(paths: Sequence[Path], out_dir: Path, cfg: WaterlineConfig, progress: Progress | None = None) -> ReplayResult:
    """Run the whole mission and write the results under ``out_dir``."""
    src = ReplaySource(paths, follow_s=cfg.replay.follow_s)
    usvs = src.info.robots("usv")
    if len(usvs) != 1:
        raise WaterlineError(f"a replay needs exactly one USV in waterline.robots, found {usvs or 'none'}")
    usv = usvs[0]
    auvs = src.info.robots("auv")
    ids = robot_ids(auvs, cfg.team.robot_ids)
    auv_pipes = {r: AuvPipeline(r, ids[r], src.info, cfg.auv, cfg.frames) for r in auvs}
    usv_pipe = UsvPipeline(usv, src.info, cfg.usv, cfg.frames, {i: r for r, i in ids.items()})
    rng = np.random.default_rng(cfg.replay.seed)
    links = SimulatedLinks(usv, {r: AcousticLink(cfg.replay.link, rng) for r in auvs})
    pipelines: dict[str, Pipeline] = {usv: usv_pipe, **auv_pipes}
    stats = run(_raw_units(src), pipelines, [links], progress=progress)
    link_stats = {r: link.stats.as_dict() for r, link in links.links.items()}
    return write_outputs(out_dir, usv_pipe.result(), stats, cfg, auv_pipes, link_stats)
