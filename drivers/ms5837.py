"""Direct I2C MS5837 (Blue Robotics Bar02 = MS5837-02BA, Bar30 = MS5837-30BA): PROM CRC, compensation, depth.

Offline and bench use only: the live source, the recorder and the pipelines take depth from the autopilot's
MAVLink stream (``drivers.mavlink_depth``, recorded as ``/<robot>/mavlink/raw``); no live config opens an
I2C sensor, and a recording has no channel for direct MS5837 readings. :class:`Ms5837` reads a sensor on the
bench (or a vehicle without autopilot, in a script of its own) and gives the same :class:`DepthReading`.

Protocol and arithmetic: docs/WIRE_FORMATS.md §6 (from the TE datasheets / AN520 and the Blue Robotics
libraries). All compensation is integer arithmetic with floor semantics (Python ``>>`` on negative numbers), which is
what makes the 30BA datasheet vector come out at TEMP = 1981 (C truncation would give 1982).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from drivers.mavlink_depth import DepthConfig, DepthReading, depth_from_scaled_pressure
from protocol.errors import WaterlineError

ADDRESS = 0x76
CMD_RESET = 0x1E
CMD_ADC_READ = 0x00
OSR = (256, 512, 1024, 2048, 4096, 8192)
Model = Literal["02BA", "30BA"]


def cmd_prom_read(i: int) -> int:
    """PROM read command of word ``i`` (0..6)."""
    if not 0 <= i <= 6:
        raise WaterlineError(f"MS5837 PROM word {i} out of 0..6")
    return 0xA0 + 2 * i


def cmd_convert_d1(osr: int) -> int:
    """Start a pressure (D1) conversion at oversampling ``osr``."""
    return 0x40 + 2 * _osr_index(osr)


def cmd_convert_d2(osr: int) -> int:
    """Start a temperature (D2) conversion at oversampling ``osr``."""
    return 0x50 + 2 * _osr_index(osr)


def conversion_time_s(osr: int) -> float:
    """Worst-case conversion time (about 2.2 µs x OSR, rounded up; 18 ms at 8192)."""
    return 2.2e-6 * OSR[_osr_index(osr)] + 0.5e-3


def _osr_index(osr: int) -> int:
    if osr not in OSR:
        raise WaterlineError(f"MS5837 OSR {osr} not one of {OSR}")
    return OSR.index(osr)


# ---------------------------------------------------------------------------------------------- PROM


def crc4_an520(words: Sequence[int]) -> int:
    """The AN520 CRC-4 over eight 16-bit words (MSB first), with the CRC nibble already cleared by the caller."""
    rem = 0
    for i in range(16):
        w = words[i >> 1]
        rem ^= (w & 0xFF) if i & 1 else (w >> 8)
        for _ in range(8):
            rem = ((rem << 1) ^ 0x3000) if rem & 0x8000 else rem << 1
            rem &= 0xFFFF
    return (rem >> 12) & 0xF


def crc4(prom: Sequence[int]) -> int:
    """CRC-4 of an MS5837 PROM (C0..C6); the input is not modified. Compare with ``prom[0] >> 12``."""
    if len(prom) < 7:
        raise WaterlineError(f"MS5837 PROM has {len(prom)} words, want 7")
    return crc4_an520([prom[0] & 0x0FFF, *prom[1:7], 0])


def prom_valid(prom: Sequence[int]) -> bool:
    """True if the CRC nibble of C0 matches the PROM contents."""
    return len(prom) >= 7 and crc4(prom) == (prom[0] >> 12) & 0xF


def model_from_prom(prom: Sequence[int]) -> Model:
    """Tell 02BA from 30BA by C1 as the Blue Robotics library does (02BA: 37000 < C1 <= 49000)."""
    c1 = prom[1]
    if 37000 < c1 <= 49000:
        return "02BA"
    if 26000 <= c1 <= 37000:
        return "30BA"
    raise WaterlineError(f"MS5837 C1 = {c1} is neither a 02BA nor a 30BA")


# ---------------------------------------------------------------------------------------------- compensation


@dataclass(frozen=True, slots=True)
class Ms5837Reading:
    """A compensated sample: ``p`` in device units (02BA 0.01 mbar, 30BA 0.1 mbar), ``temp`` in 0.01 °C."""

    p: int
    temp: int
    model: Model

    @property
    def pressure_pa(self) -> float:
        return float(self.p * (1 if self.model == "02BA" else 10))

    @property
    def pressure_hpa(self) -> float:
        return self.pressure_pa / 100.0

    @property
    def temperature_c(self) -> float:
        return self.temp / 100.0


def compensate(prom: Sequence[int], d1: int, d2: int, *, model: Model, second_order: bool = True) -> Ms5837Reading:
    """First (and optionally second) order compensation of raw 24-bit D1 (pressure), D2 (temperature)."""
    if model not in ("02BA", "30BA"):
        raise WaterlineError(f"MS5837 model must be 02BA or 30BA, not {model!r}")
    c = prom
    dt = d2 - c[5] * 2**8
    temp = 2000 + ((dt * c[6]) >> 23)
    if model == "02BA":
        off = c[2] * 2**17 + ((c[4] * dt) >> 6)
        sens = c[1] * 2**16 + ((c[3] * dt) >> 7)
        p_shift = 15
    else:
        off = c[2] * 2**16 + ((c[4] * dt) >> 7)
        sens = c[1] * 2**15 + ((c[3] * dt) >> 8)
        p_shift = 13
    ti = offi = sensi = 0
    if second_order:
        ti, offi, sensi = _second_order(model, dt, temp)
    p = (((d1 * (sens - sensi)) >> 21) - (off - offi)) >> p_shift
    return Ms5837Reading(p=p, temp=temp - ti, model=model)


def _second_order(model: Model, dt: int, temp: int) -> tuple[int, int, int]:
    """(Ti, OFFi, SENSi) of the datasheet's second-order temperature compensation."""
    t2 = (temp - 2000) ** 2
    if model == "02BA":
        if temp >= 2000:
            return 0, 0, 0
        return (11 * dt * dt) >> 35, (31 * t2) >> 3, (63 * t2) >> 5
    if temp >= 2000:
        return (2 * dt * dt) >> 37, t2 >> 4, 0
    ti, offi, sensi = (3 * dt * dt) >> 33, (3 * t2) >> 1, (5 * t2) >> 3
    if temp < -1500:
        offi += 7 * (temp + 1500) ** 2
        sensi += 4 * (temp + 1500) ** 2
    return ti, offi, sensi


# ---------------------------------------------------------------------------------------------- live


class SMBusLike(Protocol):
    def write_byte(self, addr: int, value: int) -> Any: ...
    def read_word_data(self, addr: int, register: int) -> int: ...
    def read_i2c_block_data(self, addr: int, register: int, length: int) -> list[int]: ...


class Ms5837:
    """A live MS5837 on I2C via ``smbus2`` (optional: a :class:`WaterlineError` if it is not installed).

    ``bus`` is an I2C bus number or an already-open SMBus-like object. The PROM is read and CRC-checked at
    construction; ``model=None`` detects 02BA/30BA from C1.
    """

    def __init__(
        self,
        bus: int | SMBusLike = 1,
        *,
        address: int = ADDRESS,
        model: Model | None = None,
        osr: int = 8192,
    ) -> None:
        if isinstance(bus, int):
            try:
                import smbus2
            except ImportError:
                raise WaterlineError("the direct MS5837 path needs the 'smbus2' package (pip install smbus2)") from None
            try:
                self._bus: SMBusLike = smbus2.SMBus(bus)
            except OSError as e:
                raise WaterlineError(f"cannot open I2C bus {bus}: {e}") from None
        else:
            self._bus = bus
        self.address = address
        self.osr = osr
        _osr_index(osr)
        try:
            self._bus.write_byte(address, CMD_RESET)
            time.sleep(0.01)
            self.prom = tuple(self._read_prom_word(i) for i in range(7))
        except OSError as e:
            raise WaterlineError(f"MS5837 at 0x{address:02x} does not answer: {e}") from None
        if not prom_valid(self.prom):
            raise WaterlineError(f"MS5837 PROM CRC mismatch: {[hex(w) for w in self.prom]}")
        self.model: Model = model or model_from_prom(self.prom)

    def _read_prom_word(self, i: int) -> int:
        w = self._bus.read_word_data(self.address, cmd_prom_read(i))
        return ((w & 0xFF) << 8) | (w >> 8)  # smbus returns the MSB-first word byte-swapped

    def _convert(self, cmd: int) -> int:
        self._bus.write_byte(self.address, cmd)
        time.sleep(conversion_time_s(self.osr))
        b = self._bus.read_i2c_block_data(self.address, CMD_ADC_READ, 3)
        return b[0] << 16 | b[1] << 8 | b[2]

    def read_raw(self) -> tuple[int, int]:
        """One (D1, D2) conversion pair."""
        try:
            return self._convert(cmd_convert_d1(self.osr)), self._convert(cmd_convert_d2(self.osr))
        except OSError as e:
            raise WaterlineError(f"MS5837 read failed: {e}") from None

    def read(self) -> Ms5837Reading:
        d1, d2 = self.read_raw()
        return compensate(self.prom, d1, d2, model=self.model)

    def read_depth(self, config: DepthConfig | None = None) -> DepthReading:
        """A :class:`DepthReading` like the MAVLink path's (``time_boot_ms`` = host monotonic ms)."""
        cfg = config or DepthConfig()
        r = self.read()
        depth = depth_from_scaled_pressure(r.pressure_hpa, cfg)
        return DepthReading(time.monotonic_ns() // 1_000_000, r.pressure_hpa, r.temperature_c, depth)
