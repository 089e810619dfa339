"""A recorder fed over loopback UDP, killed with SIGKILL at a random point: every complete chunk is readable."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from drivers.replay import ReplaySource

ROOT = Path(__file__).parents[1]
PER_CHUNK = 11  # log times 0.1 s apart, chunk_seconds=1: a chunk closes on the message 1 s after its first
# The child records every datagram as a DVL unit with log time = 0.1 s x its index, and acknowledges each.
CHILD = """
import sys
from drivers.config import RecordingConfig
from drivers.record import Recorder
from drivers.source import RawMessage
from drivers.udp import UdpReceiver
rx = UdpReceiver("127.0.0.1", 0, timeout=10.0)
rec = Recorder(sys.argv[1], {"auv1": "auv"}, config=RecordingConfig(chunk_seconds=1.0))
print(rx.address[1], flush=True)
for i, (data, _) in enumerate(rx):
    rec.write(RawMessage("/auv1/dvl/raw", data, 1_700_000_000_000_000_000 + i * 100_000_000))
    print(i, flush=True)
"""


def test_sigkill_recorder_keeps_every_complete_chunk(tmp_path: Path) -> None:
    rng = np.random.default_rng(int(time.time()))
    for run in range(3):
        path = tmp_path / f"rec{run}.mcap"
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(path)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert child.stdout is not None
        try:
            port = int(child.stdout.readline())
            kill_after = int(rng.integers(5, 120))
            sent: list[bytes] = []
            acked = -1
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                while acked + 1 < kill_after:  # one datagram at a time, so the ack says what was written
                    payload = f"unit {len(sent)} ".encode() * int(rng.integers(1, 40))
                    tx.sendto(payload, ("127.0.0.1", port))
                    sent.append(payload)
                    acked = int(child.stdout.readline())
                    assert acked == len(sent) - 1
        finally:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=10)
        got = [m.data for m in ReplaySource([path])]
        assert got == sent[: len(got)]  # what was recovered is exactly what was sent, in order
        complete_chunks = (len(sent) - 1) // PER_CHUNK  # chunks the writer had closed when it was killed
        assert len(got) >= complete_chunks * PER_CHUNK, (run, len(sent), len(got))
