"""Where each robot's live sensors are: sockets and serial ports (the ``live:`` section of the YAML config).

A sensor left unset is not opened. The Oculus, DVL and VN-100 reuse their drivers' own link settings.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.sonar_dvl_config import DvlConfig, OculusConfig
from drivers.vectornav import VectorNavConfig


class UdpEndpoint(BaseModel):
    """A UDP port to listen on."""

    model_config = ConfigDict(extra="forbid")
    host: str = Field("0.0.0.0", description="Address to bind (0.0.0.0 = every interface).")
    port: int = Field(..., ge=0, le=65535, description="UDP port.")


class MavlinkEndpoint(BaseModel):
    """The autopilot's MAVLink stream (the Bar02 arrives as SCALED_PRESSURE2)."""

    model_config = ConfigDict(extra="forbid")
    connection: str = Field(
        "udpin:0.0.0.0:14550", description="pymavlink connection string: udpin:HOST:PORT, or a serial device like /dev/ttyACM0."
    )
    baudrate: int = Field(115200, gt=0, description="Serial baud rate (serial connections only).")


class ModemEndpoint(BaseModel):
    """The acoustic modem: a serial port, or UDP (a modem gateway or a simulated link)."""

    model_config = ConfigDict(extra="forbid")
    transport: Literal["serial", "udp"] = Field("serial", description="'serial' or 'udp'.")
    device: str = Field("/dev/ttyUSB1", description="Serial device (serial transport), used for both directions.")
    baudrate: int = Field(19200, gt=0, description="Serial baud rate.")
    listen_host: str = Field("0.0.0.0", description="UDP address to bind for received frames.")
    listen_port: int | None = Field(None, ge=0, le=65535, description="UDP port of received frames (None: do not receive).")
    send_host: str = Field("127.0.0.1", description="UDP destination of sent frames.")
    send_port: int | None = Field(None, ge=1, le=65535, description="UDP port sent frames go to (None: do not send).")
    receive: bool = Field(True, description="Read received frames (recorded as /<robot>/modem/rx).")


class RobotLiveConfig(BaseModel):
    """One vehicle's live sensors and their extrinsics in its body frame."""

    model_config = ConfigDict(extra="forbid")
    velodyne: UdpEndpoint | None = Field(None, description="Velodyne data packets (port 2368).")
    velodyne_position: UdpEndpoint | None = Field(None, description="Velodyne position packets (port 8308).")
    oculus: OculusConfig | None = Field(None, description="Oculus sonar TCP link and SimpleFire settings.")
    dvl: DvlConfig | None = Field(None, description="Nortek DVL over TCP or serial.")
    imu: VectorNavConfig | None = Field(
        None, description="VN-100 serial port (configured at start when it asks for binary or ASCII changes)."
    )
    mavlink: MavlinkEndpoint | None = Field(None, description="Autopilot MAVLink (Bar02 depth).")
    modem: ModemEndpoint | None = Field(None, description="Acoustic modem.")
    extrinsics: dict[str, str] = Field(
        default_factory=dict,
        description="Sensor (velodyne, oculus, dvl, imu, depth) -> 'x y z roll pitch yaw' in the body frame.",
    )


class LiveConfig(BaseModel):
    """Every robot's live endpoints, and how the live source buffers."""

    model_config = ConfigDict(extra="forbid")
    robots: dict[str, RobotLiveConfig] = Field(default_factory=dict, description="Robot id -> its live sensors.")
    queue_size: int = Field(
        20000, ge=16, description="Units buffered between the reader threads and the pipeline; more are dropped and counted."
    )
    idle_timeout_s: float | None = Field(
        None, gt=0, description="End the live source after this long without any unit (None: run until stopped)."
    )

    @model_validator(mode="after")
    def _check(self) -> LiveConfig:
        from drivers.source import SENSORS
        from protocol.geometry import Extrinsic

        for robot, rc in self.robots.items():
            for sensor, text in rc.extrinsics.items():
                if sensor not in SENSORS:
                    raise ValueError(f"{robot}.extrinsics: unknown sensor {sensor!r} (want one of {', '.join(SENSORS)})")
                Extrinsic.parse(text)
        return self

    def robot(self, name: str) -> RobotLiveConfig:
        """The live config of ``name``; ConfigError when the config has none."""
        from protocol.errors import ConfigError

        if name not in self.robots:
            raise ConfigError(f"live.robots has no robot {name!r} (have: {', '.join(sorted(self.robots)) or 'none'})")
        return self.robots[name]
