"""Robot clocks against a reference clock, as recorded in the ``waterline.clock_offsets`` metadata.

Each robot stamps with its own clock: robot = reference + offset_s + drift_ppm * 1e-6 * (reference - t0),
t0 being the first log time of the file in the reference clock (RECORDING.md). Only simulation (to schedule
a simulated acoustic link) and evaluation use this; the estimator never does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from drivers.replay import McapFile
from protocol.errors import ConfigError

CLOCK_OFFSETS_METADATA = "waterline.clock_offsets"


@dataclass(frozen=True, slots=True)
class RobotClock:
    """One robot's clock: offset (s) at t0 and drift (ppm) against the reference."""

    offset_s: float = 0.0
    drift_ppm: float = 0.0

    @classmethod
    def parse(cls, text: str) -> RobotClock:
        """From the metadata value ``"offset_s drift_ppm"``."""
        try:
            offset_s, drift_ppm = (float(v) for v in text.split())
        except ValueError:
            raise ConfigError(f"bad clock offset {text!r}: want 'offset_s drift_ppm'") from None
        return cls(offset_s, drift_ppm)

    def format(self) -> str:
        return f"{self.offset_s!r} {self.drift_ppm!r}"


@dataclass(frozen=True)
class ClockModel:
    """Every robot's clock against the reference; a robot not listed runs on the reference (0 0).

    Times are seconds (UNIX epoch); ``t0_ref_s`` is the reference time at which the offsets hold.
    """

    t0_ref_s: float
    clocks: Mapping[str, RobotClock] = field(default_factory=dict)

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, str], first_log_s: Mapping[str, float]) -> ClockModel:
        """From the ``waterline.clock_offsets`` record of a file and the first log time (robot clock) of each
        robot in it: t0 is the earliest of those first times in the reference clock."""
        clocks = {robot: RobotClock.parse(v) for robot, v in metadata.items()}
        if not first_log_s:
            raise ConfigError("a clock model needs the first log time of at least one robot")
        # at reference t0 the drift term vanishes, so the robot that logged first gives t0 = first - offset;
        # every other robot's candidate lies later (robot clocks are increasing in the reference)
        t0 = min(t - clocks.get(r, RobotClock()).offset_s for r, t in first_log_s.items())
        return cls(t0, clocks)

    @classmethod
    def from_recordings(cls, paths: Sequence[Path]) -> ClockModel:
        """From MCAP recordings (one robot or several per file, complete or truncated): their
        ``waterline.clock_offsets`` records and each robot's first log time. Files of one mission share t0; the
        earliest is taken (a difference of a second in t0 moves a 50 ppm clock by 50 us)."""
        return cls.from_files([McapFile(p) for p in paths])

    @classmethod
    def from_files(cls, files: Sequence[McapFile]) -> ClockModel:
        """As ``from_recordings``, from files already opened (a truncated file's metadata is recovered too: the
        recorder writes it before any chunk)."""
        offsets: dict[str, str] = {}
        t0s: list[float] = []
        for file in files:
            meta = file.metadata.get(CLOCK_OFFSETS_METADATA, {})
            # the units only: what the replay runs on must not depend on the truth
            first = {robot: t_ns * 1e-9 for robot, t_ns in file.first_log_times().items()}
            if first:
                t0s.append(cls.from_metadata(meta, first).t0_ref_s)
            offsets |= meta
        if not t0s:
            raise ConfigError(f"no messages in {', '.join(str(f.path) for f in files)} to place the clocks' t0")
        return cls(min(t0s), {robot: RobotClock.parse(v) for robot, v in offsets.items()})

    def metadata(self) -> dict[str, str]:
        """The ``waterline.clock_offsets`` record."""
        return {robot: c.format() for robot, c in self.clocks.items()}

    def _clock(self, robot: str) -> RobotClock:
        return self.clocks.get(robot, RobotClock())

    def to_robot(self, robot: str, t_ref_s: float) -> float:
        """Robot clock reading at reference time t_ref_s."""
        c = self._clock(robot)
        return t_ref_s + c.offset_s + c.drift_ppm * 1e-6 * (t_ref_s - self.t0_ref_s)

    def to_reference(self, robot: str, t_robot_s: float) -> float:
        """Reference time at which the robot's clock reads t_robot_s."""
        c = self._clock(robot)
        d = c.drift_ppm * 1e-6
        return (t_robot_s - c.offset_s + d * self.t0_ref_s) / (1.0 + d)

    def robot_to_robot(self, src: str, dst: str, t_src_s: float) -> float:
        """dst's clock reading when src's clock reads t_src_s."""
        return self.to_robot(dst, self.to_reference(src, t_src_s))
