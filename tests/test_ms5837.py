"""MS5837-02BA/30BA: commands, PROM CRC-4, compensation vectors, the live class over a fake bus."""

from __future__ import annotations

import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.mavlink_depth import DepthConfig
from drivers.ms5837 import (
    CMD_RESET,
    Ms5837,
    cmd_convert_d1,
    cmd_convert_d2,
    cmd_prom_read,
    compensate,
    crc4,
    crc4_an520,
    model_from_prom,
    prom_valid,
)
from protocol.errors import WaterlineError

C_02BA = [46372, 43981, 29059, 27842, 31553, 28165]
D_02BA = (6465444, 8077636)
C_30BA = [34982, 36352, 20328, 22354, 26646, 26146]
D_30BA = (4958179, 6815414)


def with_crc(coeffs: list[int], product: int = 0x15 << 5) -> list[int]:
    prom = [product, *coeffs]
    return [prom[0] | crc4(prom) << 12, *coeffs]


def float_reference(c: list[int], d1: int, d2: int, model: str) -> tuple[float, float]:
    """The Blue Robotics python library's way (float division), as an independent check: (P, TEMP)."""
    c = [0, *c]
    dt = d2 - c[5] * 256
    temp = 2000 + dt * c[6] / 2**23
    if model == "02BA":
        off, sens, shift = c[2] * 2**17 + c[4] * dt / 2**6, c[1] * 2**16 + c[3] * dt / 2**7, 2**15
        ti = offi = sensi = 0.0
        if temp < 2000:
            ti, offi, sensi = 11 * dt * dt / 2**35, 31 * (temp - 2000) ** 2 / 8, 63 * (temp - 2000) ** 2 / 32
    else:
        off, sens, shift = c[2] * 2**16 + c[4] * dt / 2**7, c[1] * 2**15 + c[3] * dt / 2**8, 2**13
        if temp < 2000:
            ti, offi, sensi = 3 * dt * dt / 2**33, 3 * (temp - 2000) ** 2 / 2, 5 * (temp - 2000) ** 2 / 8
            if temp < -1500:
                offi += 7 * (temp + 1500) ** 2
                sensi += 4 * (temp + 1500) ** 2
        else:
            ti, offi, sensi = 2 * dt * dt / 2**37, (temp - 2000) ** 2 / 16, 0.0
    p = (d1 * (sens - sensi) / 2**21 - (off - offi)) / shift
    return p, temp - ti


def test_commands() -> None:
    assert CMD_RESET == 0x1E
    assert [cmd_prom_read(i) for i in range(7)] == [0xA0, 0xA2, 0xA4, 0xA6, 0xA8, 0xAA, 0xAC]
    assert [cmd_convert_d1(o) for o in (256, 512, 1024, 2048, 4096, 8192)] == [0x40, 0x42, 0x44, 0x46, 0x48, 0x4A]
    assert [cmd_convert_d2(o) for o in (256, 8192)] == [0x50, 0x5A]
    with pytest.raises(WaterlineError):
        cmd_convert_d1(300)
    with pytest.raises(WaterlineError):
        cmd_prom_read(7)


def test_crc4_an520_vector() -> None:
    assert crc4_an520([0x3132, 0x3334, 0x3536, 0x3738, 0x3940, 0x4142, 0x4344, 0x4500]) == 0xB


def test_crc4_does_not_mutate_and_detects_bit_flips() -> None:
    prom = with_crc(C_02BA)
    before = list(prom)
    assert prom_valid(prom) and crc4(prom) == prom[0] >> 12
    assert prom == before and len(prom) == 7
    assert prom_valid(tuple(prom))
    for word in range(7):
        for bit in range(16):
            bad = list(prom)
            bad[word] ^= 1 << bit
            assert not prom_valid(bad), (word, bit)
    assert not prom_valid(prom[:6])
    with pytest.raises(WaterlineError):
        crc4(prom[:6])


def test_02ba_datasheet_vector() -> None:
    r = compensate([0, *C_02BA], *D_02BA, model="02BA")
    assert r.p == 110002 and r.temp == 2000
    assert r.pressure_pa == 110002.0 and r.pressure_hpa == pytest.approx(1100.02) and r.temperature_c == 20.0
    assert compensate([0, *C_02BA], *D_02BA, model="02BA", second_order=False) == r  # TEMP = 20 degC: no 2nd order


def test_30ba_datasheet_vector_floor_semantics() -> None:
    first = compensate([0, *C_30BA], *D_30BA, model="30BA", second_order=False)
    assert first.temp == 1981  # floor; C truncation would give 1982
    assert first.p == 39998 and first.pressure_hpa == pytest.approx(3999.8)
    assert compensate([0, *C_30BA], *D_30BA, model="30BA").p == 39998


def test_02ba_second_order_cold() -> None:
    d2 = C_02BA[4] * 256 - 100_000  # dT = -100000: TEMP = 2000 + floor(-335.75) = 1664
    r1 = compensate([0, *C_02BA], D_02BA[0], d2, model="02BA", second_order=False)
    r2 = compensate([0, *C_02BA], D_02BA[0], d2, model="02BA")
    assert r1.temp == 1664
    assert r2.temp == 1664 - 3  # Ti = floor(11e10 / 2^35) = 3
    p_ref, t_ref = float_reference(C_02BA, D_02BA[0], d2, "02BA")
    assert abs(r2.p - p_ref) <= 1.5 and abs(r2.temp - t_ref) <= 1.0
    # D1*SENSi/2^21 = 685245 outweighs OFFi = 437472: P drops by about 247773 / 2^15 = 7.6 counts
    assert r1.p - r2.p in (7, 8)


@given(st.integers(0, 2**24 - 1), st.integers(-4000, 8500), st.sampled_from(["02BA", "30BA"]))
def test_integer_math_tracks_the_float_reference(d1: int, temp_cdeg: int, model: str) -> None:
    """Over -40..85 degC; the float reference squares an unrounded TEMP, hence a few counts of slack."""
    c = C_02BA if model == "02BA" else C_30BA
    d2 = c[4] * 256 + round((temp_cdeg - 2000) * 2**23 / c[5])
    r = compensate([0, *c], d1, d2, model=model)  # type: ignore[arg-type]
    p_ref, t_ref = float_reference(c, d1, d2, model)
    assert abs(r.temp - t_ref) <= 2.0
    assert abs(r.p - p_ref) <= (10 if model == "02BA" else 40)  # bound of that slack at -40 degC


def test_model_detection() -> None:
    assert model_from_prom([0, *C_02BA]) == "02BA"
    assert model_from_prom([0, *C_30BA]) == "30BA"
    with pytest.raises(WaterlineError):
        model_from_prom([0, 60000, 0, 0, 0, 0, 0])
    with pytest.raises(WaterlineError):
        compensate([0, *C_02BA], 1, 1, model="05BA")  # type: ignore[arg-type]


class FakeBus:
    """An SMBus stand-in holding a PROM and answering conversions with fixed ADC values."""

    def __init__(self, prom: list[int], d1: int, d2: int) -> None:
        self.prom, self.adc = prom, {0x4: d1, 0x5: d2}
        self.writes: list[int] = []
        self._last = 0

    def write_byte(self, addr: int, value: int) -> None:
        assert addr == 0x76
        self.writes.append(value)
        self._last = value

    def read_word_data(self, addr: int, register: int) -> int:
        w = self.prom[(register - 0xA0) // 2]
        return ((w & 0xFF) << 8) | (w >> 8)  # what smbus returns for an MSB-first word

    def read_i2c_block_data(self, addr: int, register: int, length: int) -> list[int]:
        assert register == 0x00 and length == 3
        v = self.adc[self._last >> 4]
        return [v >> 16, (v >> 8) & 0xFF, v & 0xFF]


def test_live_class_over_a_fake_bus() -> None:
    bus = FakeBus(with_crc(C_02BA), *D_02BA)
    dev = Ms5837(bus, osr=256)
    assert dev.model == "02BA" and dev.prom == tuple(with_crc(C_02BA))
    r = dev.read()
    assert r.p == 110002 and r.temp == 2000
    assert bus.writes == [0x1E, 0x40, 0x50]
    d = dev.read_depth(DepthConfig(surface_pressure_hpa=1000.02, fluid_density=1000.0, g=10.0))
    assert d.depth_m == pytest.approx(100 * 100 / (1000 * 10)) and d.temperature_c == 20.0
    bad = with_crc(C_02BA)
    bad[3] ^= 4
    with pytest.raises(WaterlineError, match="CRC"):
        Ms5837(FakeBus(bad, *D_02BA))


def test_live_class_without_smbus2(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "smbus2", None)  # makes `import smbus2` raise ImportError
    with pytest.raises(WaterlineError, match="smbus2"):
        Ms5837(1)
