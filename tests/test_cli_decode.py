"""``waterline decode`` on every real capture, and on an MCAP recording of the same bytes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from drivers.pcap import PcapReader
from drivers.record import Recorder
from drivers.source import RawMessage
from tools.cli import app

runner = CliRunner()


def _run(*args: str) -> list[dict]:
    r = runner.invoke(app, list(args))
    assert r.exit_code == 0, r.output
    return [json.loads(line) for line in r.stdout.splitlines()]


@pytest.mark.parametrize(
    ("sensor", "name", "decoded", "rejected"),
    [
        ("velodyne", "vlp32c_nebula_5scans.pcap", 379, 0),
        ("velodyne", "vlp16_example.pcap", 84, 0),
        ("oculus", "oculus_one_ping_8bit.raw", 1, 0),
        ("dvl", "nortek_dvl_df21_pass.bin", 1, 0),
        ("dvl", "nortek_dvl_df21_badsoundspeed.bin", 0, 1),
        ("dvl", "nortek_dvl_df21_fail.bin", 0, 1),
        ("imu", "vn100_binary_F00294.bin", 99, 0),
        ("mavlink", "ardusub_small.tlog", 35912, 4),
    ],
)
def test_decode_real_captures(real_dir: Path, sensor: str, name: str, decoded: int, rejected: int) -> None:
    lines = _run("decode", sensor, str(real_dir / name))
    summary = lines[-1]["summary"]
    assert (summary["decoded"], summary["rejected"]) == (decoded, rejected)
    assert len(lines) >= 1 + (decoded > 0)


def test_decode_mavlink_depth_readings(real_dir: Path) -> None:
    lines = _run("decode", "mavlink", str(real_dir / "ardusub_small.tlog"))
    assert lines[-1]["summary"]["depth_readings"] == 635
    assert sum("depth_m" in rec for rec in lines[:-1]) == 635


def test_decode_velodyne_writes_scans(real_dir: Path, tmp_path: Path) -> None:
    lines = _run(
        "decode",
        "velodyne",
        str(real_dir / "vlp32c_nebula_5scans.pcap"),
        "--out",
        str(tmp_path),
        "--calibration",
        str(real_dir / "vlp32c_calibration_nebula.yaml"),
    )
    files = sorted(tmp_path.glob("scan_*.npy"))
    assert len(files) == lines[-1]["summary"]["scans"] >= 5
    scan = np.load(files[1])
    assert scan.dtype == np.float32 and scan.shape[1] == 6 and len(scan) > 20000


def test_decode_from_mcap_matches_raw(real_dir: Path, tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    with Recorder(path, {"usv": "usv", "auv1": "auv"}) as rec:
        for d in PcapReader(real_dir / "vlp32c_nebula_5scans.pcap", {2368}):
            rec.write(RawMessage("/usv/velodyne/packets", d.payload, d.timestamp_ns))
        rec.write(RawMessage("/auv1/imu/raw", (real_dir / "vn100_binary_F00294.bin").read_bytes()[:500], 1))
        rec.write(RawMessage("/auv1/oculus/raw", (real_dir / "oculus_one_ping_8bit.raw").read_bytes(), 2))
    assert _run("decode", "velodyne", str(path))[-1]["summary"]["decoded"] == 379
    oc = _run("decode", "oculus", str(path))
    assert oc[-1]["summary"]["decoded"] == 1 and oc[0]["n_beams"] == 256


def test_decode_errors_are_one_line(tmp_path: Path) -> None:
    r = runner.invoke(app, ["decode", "sonar", str(tmp_path / "x")])
    assert r.exit_code == 64 and "'sonar' is not one of" in r.output  # a usage error, not a data error
    r = runner.invoke(app, ["decode", "dvl", str(tmp_path / "missing.bin")])
    assert r.exit_code == 2 and "no such file" in r.output
