"""``waterline export``: a recording of the real captures decoded into standard ROS 2 messages, read back two ways."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from drivers.mavlink_depth import TlogReader, depth_from_frame
from drivers.nortek import encode_df21
from drivers.oculus import decode_message
from drivers.pcap import PcapReader
from drivers.record import Recorder
from drivers.source import RawMessage
from drivers.vectornav import VectorNavFramer
from tools.cli import app
from tools.export import POINT_DTYPE

runner = CliRunner()
T0 = 1_765_000_000_000_000_000
DEPTH_FRAMES = 40


def _depth_frames(real_dir: Path) -> list[bytes]:
    frames = []
    for rec in TlogReader(real_dir / "ardusub_small.tlog"):
        if depth_from_frame(rec.frame) is not None:
            frames.append(rec.frame)
            if len(frames) == DEPTH_FRAMES:
                break
    return frames


@pytest.fixture(scope="module")
def real_recording(real_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real VLP-32C packets, Oculus ping, VN-100 stream and ArduSub depth frames, and a valid DF21, as one recording."""
    path = tmp_path_factory.mktemp("export") / "real.mcap"
    with Recorder(path, {"usv": "usv", "auv1": "auv"}) as rec:
        for d in PcapReader(real_dir / "vlp32c_nebula_5scans.pcap", {2368}):
            rec.write(RawMessage("/usv/velodyne/packets", d.payload, d.timestamp_ns))
        t = T0
        rec.write(RawMessage("/auv1/oculus/raw", (real_dir / "oculus_one_ping_8bit.raw").read_bytes(), t))
        for unit in VectorNavFramer().feed((real_dir / "vn100_binary_F00294.bin").read_bytes()):
            t += 10_000_000
            rec.write(RawMessage("/auv1/imu/raw", unit, t))
        rec.write(RawMessage("/auv1/dvl/raw", (real_dir / "nortek_dvl_df21_pass.bin").read_bytes(), t + 1))  # in air: invalid
        df21 = encode_df21(
            serial=1, stamp_unix=1.7e9, vel_xyz=np.array([0.5, -0.25, 0.01]), valid=True, dist_beam=np.full(4, 5.0)
        )
        rec.write(RawMessage("/auv1/dvl/raw", df21, t + 2))
        for frame in _depth_frames(real_dir):
            t += 10_000_000
            rec.write(RawMessage("/auv1/mavlink/raw", frame, t))
        rec.write_ground_truth("auv1", t, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0, 1.0))
    return path


def _decoded_scans(path: Path) -> list[dict]:
    r = runner.invoke(app, ["decode", "velodyne", str(path)])
    assert r.exit_code == 0, r.output
    return [rec for rec in map(json.loads, r.stdout.splitlines()) if rec.get("type") == "velodyne_scan"]


def test_export_reads_back_in_rosbags_and_mcap(real_recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "decoded.mcap"
    r = runner.invoke(app, ["export", str(real_recording), "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["skipped"] == {"/auv1/dvl/raw": 1}  # the in-air DF21 has no valid velocity
    scans = _decoded_scans(real_recording)
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([out], default_typestore=typestore) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {
            "/usv/velodyne/points": "sensor_msgs/msg/PointCloud2",
            "/auv1/oculus/image": "sensor_msgs/msg/Image",
            "/auv1/oculus/axes": "std_msgs/msg/Float32MultiArray",
            "/auv1/imu/data": "sensor_msgs/msg/Imu",
            "/auv1/dvl/twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
            "/auv1/depth/pressure": "sensor_msgs/msg/FluidPressure",
            "/auv1/ground_truth": "geometry_msgs/msg/PoseStamped",
        }
        got: dict[str, list] = {}
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    clouds = got["/usv/velodyne/points"]
    assert [c.width for c in clouds] == [s["points"] for s in scans]
    assert [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in clouds] == [s["stamp_ns"] for s in scans]
    assert [f.name for f in clouds[0].fields] == ["x", "y", "z", "intensity", "ring", "time"]
    pts = np.frombuffer(clouds[1].data.tobytes(), dtype=POINT_DTYPE)
    assert set(np.unique(pts["ring"])) <= set(range(32)) and len(np.unique(pts["ring"])) == 32
    img = got["/auv1/oculus/image"][0]
    ping = decode_message((Path(__file__).parent / "data/real/oculus_one_ping_8bit.raw").read_bytes())
    assert (img.height, img.width, img.encoding) == (703, 256, "mono8")
    np.testing.assert_array_equal(img.data.reshape(703, 256), ping.image)  # type: ignore[union-attr]
    axes = got["/auv1/oculus/axes"][0]
    assert [(d.label, d.size) for d in axes.layout.dim] == [("bearing_rad", 256), ("range_m", 703)]
    assert np.rad2deg(axes.data[0]) == pytest.approx(-30.0, abs=0.1) and np.rad2deg(axes.data[255]) == pytest.approx(
        30.0, abs=0.1
    )
    assert len(got["/auv1/imu/data"]) == 99
    q = got["/auv1/imu/data"][0].orientation
    assert q.x**2 + q.y**2 + q.z**2 + q.w**2 == pytest.approx(1.0)
    tw = got["/auv1/dvl/twist"]
    assert len(tw) == 1 and (tw[0].twist.twist.linear.x, tw[0].twist.twist.linear.y) == pytest.approx((0.5, -0.25))
    pressures = [m.fluid_pressure for m in got["/auv1/depth/pressure"]]
    assert len(pressures) == DEPTH_FRAMES and all(90_000 < p < 200_000 for p in pressures)
    assert got["/auv1/ground_truth"][0].pose.position.z == -3.0

    # the mcap library's own ROS 2 decoder reads the same file
    with open(out, "rb") as f:
        widths = [
            m.width
            for _, ch, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/usv/velodyne/points"]
            )
        ]
    assert widths == [s["points"] for s in scans]


def test_export_errors(tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"not mcap")
    r = runner.invoke(app, ["export", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "o.mcap")])
    assert r.exit_code == 2 and "waterline: error:" in r.output
    assert not list(tmp_path.glob("o.mcap*"))


@pytest.mark.slow
def test_export_of_a_simulated_mission_has_every_revolution(short_mission: Path, tmp_path: Path) -> None:
    out = tmp_path / "decoded.mcap"
    r = runner.invoke(app, ["export", str(short_mission), "--out", str(out)])
    assert r.exit_code == 0, r.output
    counts = json.loads(r.stdout)["messages"]
    for topic in (
        "/usv/velodyne/points",
        "/usv/imu/data",
        "/auv1/oculus/image",
        "/auv1/oculus/axes",
        "/auv1/imu/data",
        "/auv1/dvl/twist",
        "/auv1/depth/pressure",
    ):
        assert counts.get(topic, 0) > 0, topic
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        widths = [
            reader.deserialize(raw, c.msgtype).width for c, _, raw in reader.messages() if c.topic == "/usv/velodyne/points"
        ]
    assert widths == [s["points"] for s in _decoded_scans(short_mission)]
