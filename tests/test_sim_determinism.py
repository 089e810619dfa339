"""The fast mission writer: same seed -> same bytes; batched LiDAR encoding and the OpenCV blurs equal the
reference per-packet encoder and scipy filters."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from scipy.ndimage import gaussian_filter, gaussian_filter1d

from drivers import velodyne
from tools.sim.cli import sim
from tools.sim.config import SimConfig
from tools.sim.encode import _encode_lidar
from tools.sim.lidar import LidarPacket
from tools.sim.mission import mission_info, simulate
from tools.sim.sonar import _blur


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_same_seed_writes_identical_message_streams(tmp_path: Path) -> None:
    a, b, c = (sim("harbor", seed, 2.0, 1, tmp_path / f"{name}.mcap")[0] for name, seed in (("a", 7), ("b", 7), ("c", 8)))
    ma, mb, mc = _messages(a), _messages(b), _messages(c)
    topics = {t for t, _, _ in ma}
    assert {"/usv/velodyne/packets", "/auv1/oculus/raw", "/auv1/dvl/raw", "/usv/ground_truth"} <= topics
    assert len(ma) > 3000 and ma == mb
    assert ma != mc  # and the seed matters


def test_batched_lidar_encoding_equals_the_per_packet_encoder() -> None:
    cfg = SimConfig()
    info = mission_info("bridge", 1, 0, cfg)
    events = [e for e in simulate("bridge", 1, 0.05, 0, cfg, info=info) if e.sensor == "velodyne"]
    assert len(events) > 50
    batch = _encode_lidar(events, info)
    calib = velodyne.default_calibration()
    for ev, got in zip(events, batch, strict=True):
        d: LidarPacket = ev.data  # type: ignore[assignment]
        stamp = info.robot_time_s(ev.robot, ev.t_sensor)
        ref = velodyne.encode_packet(
            np.rint(d.azimuths_deg * 100).astype(np.int64) % 36000,
            np.rint(d.distances_m / calib.distance_resolution).astype(np.uint16),
            d.reflectivity,
            int(round((stamp % 3600.0) * 1e6)) % 3_600_000_000,
            return_mode=0x37,
            product=0x28,
        )
        assert got == ref
    dec = velodyne.decode_packets(b"".join(batch), calib)
    assert dec.accepted.all()
    dist = np.stack([e.data.distances_m for e in events])
    got = dist > 0
    assert got.mean() > 0.05
    np.testing.assert_allclose(dec.distance[got], dist[got], atol=calib.distance_resolution)


def _scipy_blur(a: np.ndarray, s_rows: float, s_cols: float, mode: str) -> np.ndarray:
    return gaussian_filter1d(gaussian_filter1d(a, s_rows, axis=1, mode=mode), s_cols, axis=0, mode=mode)


@pytest.mark.parametrize(("s_rows", "s_cols"), [(1.0, 1.67), (0.7, 0.7), (2.5, 0.4)])
def test_sonar_blur_equals_scipy(s_rows: float, s_cols: float) -> None:
    a = np.random.default_rng(0).exponential(1.0, (120, 90))
    a[:, :30] = 0.0
    np.testing.assert_allclose(
        _blur(a, s_rows, s_cols, cv2.BORDER_CONSTANT), _scipy_blur(a, s_rows, s_cols, "constant"), atol=1e-12
    )
    np.testing.assert_allclose(
        _blur(a, s_rows, s_cols, cv2.BORDER_REFLECT), _scipy_blur(a, s_rows, s_cols, "reflect"), atol=1e-12
    )
    np.testing.assert_allclose(_blur(a, 0.7, 0.7, cv2.BORDER_REFLECT), gaussian_filter(a, 0.7), atol=1e-12)


def test_events_stay_in_receive_order() -> None:
    ts = [e.t for e in simulate("waterfront", 2, 0.5, 1, SimConfig(realism="ideal"))]
    assert len(ts) > 800 and all(np.diff(ts) >= 0)
    # in the field each robot's events run on its own clock: in order on it, per robot and all together
    cfg = SimConfig()
    info = mission_info("waterfront", 2, 1, cfg)
    events = list(simulate("waterfront", 2, 0.5, 1, cfg, info=info))
    on_clocks = [info.robot_time_s(e.robot, e.t) for e in events]
    assert len(events) > 800 and all(np.diff(on_clocks) >= 0)
    for robot in info.robots:
        assert all(np.diff([e.t for e in events if e.robot == robot]) >= 0)
