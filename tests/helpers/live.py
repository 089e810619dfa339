"""Running the live commands in tests: free loopback ports, ``python -m tools.cli`` subprocesses, live configs."""

from __future__ import annotations

import json
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from drivers.replay import ReplaySource

ROOT = Path(__file__).resolve().parents[2]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def units_by_topic(path: Path, topics: Iterable[str] | None = None) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for m in ReplaySource([path], topics):
        out.setdefault(m.topic, []).append(m.data)
    return out


class Cli:
    """A ``python -m tools.cli`` subprocess whose stderr is watched for the ``ready`` line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self._lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            self._lines.put(line)

    def wait_ready(self, timeout: float = 30.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.2)
            except queue.Empty:
                assert self.proc.poll() is None, "".join(self.stderr)
                continue
            if line.startswith('{"ready"'):
                return json.loads(line)["ready"]
        raise AssertionError("not ready: " + "".join(self.stderr))

    def result(self, timeout: float = 40.0) -> dict[str, Any]:
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        assert self.proc.returncode == 0, "".join(self.stderr)
        return json.loads(out.strip().splitlines()[-1])


def write_config(path: Path, live: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump({"live": live}))
    return path


def mission_live(mission: Path, tmp_path: Path) -> dict[str, Any]:
    """The ``live:`` section for the mission's USV and AUV over loopback: VLP on UDP, Oculus on TCP, DVL and
    IMUs on ptys, MAVLink on UDP, the AUV's modem frames to the USV's UDP modem port; the mission's extrinsics."""
    info = ReplaySource([mission]).info
    ext = {r: {k.split(".")[1]: e.format() for k, e in info.extrinsics.items() if k.startswith(r + ".")} for r in ("usv", "auv1")}
    modem_port = free_port()
    return {
        "idle_timeout_s": 1.5,
        "robots": {
            "usv": {
                "velodyne": {"host": "127.0.0.1", "port": free_port()},
                "imu": {"port": str(tmp_path / "usv_imu"), "binary_fields": [], "ascii_off": False},
                "modem": {"transport": "udp", "listen_host": "127.0.0.1", "listen_port": modem_port},
                "extrinsics": ext["usv"],
            },
            "auv1": {
                "oculus": {"host": "127.0.0.1", "port": free_port(socket.SOCK_STREAM)},
                "dvl": {"transport": "serial", "serial_port": str(tmp_path / "auv1_dvl")},
                "imu": {"port": str(tmp_path / "auv1_imu"), "binary_fields": [], "ascii_off": False},
                "mavlink": {"connection": f"udpin:127.0.0.1:{free_port()}"},
                "modem": {"transport": "udp", "send_port": modem_port, "receive": False},
                "extrinsics": ext["auv1"],
            },
        },
    }
