"""Tunable parameters of the Oculus sonar and Nortek DVL drivers (sections of the one YAML config)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from drivers.nortek import DEFAULT_MAX_DATA_SIZE, DEFAULT_MAX_SENTENCE
from drivers.oculus import DEFAULT_MAX_PAYLOAD


class OculusConfig(BaseModel):
    """Oculus M750d link and SimpleFire v2 settings."""

    model_config = ConfigDict(extra="forbid")

    host: str = Field("192.168.1.10", description="Sonar IP address (learn it from the UDP status broadcast).")
    port: int = Field(52100, description="Sonar TCP data/command port.")
    status_port: int = Field(52102, description="UDP port of the sonar's status broadcast.")
    range_m: float = Field(30.0, gt=0, description="Range sent in SimpleFire (metres; flag bit 0 is set).")
    gain_percent: float = Field(50.0, ge=0, le=100, description="Receiver gain sent in SimpleFire, %.")
    master_mode: int = Field(1, ge=1, le=2, description="Frequency mode: 1 = 750 kHz wide, 2 = 1.2 MHz narrow.")
    ping_rate: int = Field(0, ge=0, le=5, description="PingRateType: 0 10 Hz, 1 15 Hz, 2 40 Hz, 3 5 Hz, 4 2 Hz, 5 standby.")
    gamma: int = Field(127, ge=0, le=255, description="Gamma correction byte (127 = gamma 0.5).")
    data_16bit: bool = Field(False, description="Request 16-bit samples (flag bit 1).")
    send_gain: bool = Field(False, description="Request a per-range gain word (flag bit 2).")
    simple_return: bool = Field(True, description="Request the SimplePingResult message (flag bit 3).")
    beams_512: bool = Field(False, description="Request 512 beams instead of 256 (flag bit 6).")
    speed_of_sound: float = Field(0.0, ge=0, description="Speed of sound, m/s; 0 = computed by the sonar from salinity.")
    salinity: float = Field(0.0, ge=0, description="Salinity, ppt (0 fresh water, 35 sea water).")
    max_payload_bytes: int = Field(
        DEFAULT_MAX_PAYLOAD, gt=0, description="Largest payloadSize the framer accepts; larger headers are rejected."
    )
    link_timeout_s: float = Field(10.0, gt=0, description="Reconnect when nothing arrives for this long (ENSTA: 10 s).")
    connect_timeout_s: float = Field(5.0, gt=0, description="TCP connect timeout, s.")


class DvlConfig(BaseModel):
    """Nortek DVL1000 link and framing settings."""

    model_config = ConfigDict(extra="forbid")

    transport: str = Field("tcp", pattern="^(tcp|serial)$", description="How the DVL is read: 'tcp' or 'serial'.")
    host: str = Field("192.168.2.201", description="DVL IP address (TCP transport).")
    port: int = Field(9002, description="DVL TCP data port: 9002 binary, 9004 ASCII.")
    serial_port: str = Field("/dev/ttyUSB0", description="Serial device (serial transport).")
    baudrate: int = Field(115200, gt=0, description="Serial baud rate.")
    read_timeout_s: float = Field(0.5, gt=0, description="Read timeout of one transport read, s.")
    link_timeout_s: float = Field(10.0, gt=0, description="Reconnect the TCP link when nothing arrives for this long.")
    max_data_size: int = Field(
        DEFAULT_MAX_DATA_SIZE, gt=0, description="Largest binary dataSize the framer accepts; larger headers are rejected."
    )
    max_sentence_bytes: int = Field(
        DEFAULT_MAX_SENTENCE, gt=8, description="Longest ASCII sentence accepted, including $ and CRLF."
    )
