"""The one small interface between I/O and the pipelines.

Live transports and MCAP replay both yield :class:`RawMessage` units in receive-time order, and both
answer which robots exist and where their sensors sit, so a pipeline cannot tell live from replay.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

from drivers.topics import SENSOR_CHANNEL, split_topic
from protocol.geometry import Extrinsic

Role = Literal["usv", "auv"]
SENSORS = tuple(SENSOR_CHANNEL)


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One unit exactly as it arrived on the wire, with the host's receive time (ns, UNIX epoch)."""

    topic: str
    data: bytes
    log_time: int

    @property
    def robot(self) -> str:
        """The robot id: the first component of ``/<robot>/...``."""
        return split_topic(self.topic)[0]

    @property
    def channel(self) -> str:
        """The topic without its robot prefix, e.g. ``velodyne/packets``."""
        return split_topic(self.topic)[1]


@dataclass(frozen=True, slots=True)
class RobotInfo:
    """Roles and sensor extrinsics of the robots a source carries."""

    roles: Mapping[str, Role] = field(default_factory=dict)
    extrinsics: Mapping[str, Extrinsic] = field(default_factory=dict)

    def extrinsic(self, robot: str, sensor: str) -> Extrinsic:
        """The ``<robot>.<sensor>`` extrinsic; identity when missing (as the contract says)."""
        return self.extrinsics.get(f"{robot}.{sensor}", Extrinsic())

    def robots(self, role: Role) -> list[str]:
        return sorted(r for r, v in self.roles.items() if v == role)


@runtime_checkable
class Source(Protocol):
    """Anything that yields raw messages in receive-time order: live transports or MCAP replay."""

    info: RobotInfo

    def __iter__(self) -> Iterator[RawMessage]: ...

    def close(self) -> None: ...


@runtime_checkable
class Sink(Protocol):
    """Anything that takes raw messages: an MCAP recorder, a modem, a socket."""

    def write(self, msg: RawMessage) -> None: ...

    def close(self) -> None: ...
