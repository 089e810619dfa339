"""``waterline import``: ROS 1 and ROS 2 bags written with rosbags from the real captures, imported losslessly."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from typer.testing import CliRunner

from drivers.pcap import PcapReader
from drivers.replay import ReplaySource
from tools.cli import app

runner = CliRunner()
PACKETS_PER_SCAN = 76
SONAR_T_NS = 1_700_000_000_500_000_000
ROS1_DEFS = {
    "velodyne_msgs/msg/VelodynePacket": "time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": "Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    "waterline_msgs/msg/RawPacket": "time stamp\nuint8[] data\n",
}
ROS2_DEFS = {
    "velodyne_msgs/msg/VelodynePacket": "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    "waterline_msgs/msg/RawPacket": "builtin_interfaces/Time stamp\nuint8[] data\n",
}
PCAPS = {"vlp32c": "vlp32c_nebula_5scans.pcap", "vlp16": "vlp16_example.pcap"}
FORMS = ("ros1", "ros2_dir_db3", "ros2_db3_file", "ros2_mcap_file")


def _store(ros1: bool) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in (ROS1_DEFS if ros1 else ROS2_DEFS).items():
        types |= get_types_from_msg(text, name)
    store.register(types)
    return store


def _time(store: Any, t_ns: int) -> Any:
    return store.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)


def _header(store: Any, ros1: bool, t_ns: int) -> Any:
    kw = {"seq": 0} if ros1 else {}
    return store.types["std_msgs/msg/Header"](**kw, stamp=_time(store, t_ns), frame_id="velodyne")


def _scans(store: Any, ros1: bool, pcap: Path) -> list[tuple[int, Any]]:
    """The pcap's packets as VelodyneScan messages of PACKETS_PER_SCAN, stamped (and logged) at their last packet."""
    pkt = store.types["velodyne_msgs/msg/VelodynePacket"]
    scan = store.types["velodyne_msgs/msg/VelodyneScan"]
    packets = [(d.timestamp_ns, d.payload) for d in PcapReader(pcap, {2368})]
    out = []
    for i in range(0, len(packets), PACKETS_PER_SCAN):
        group = packets[i : i + PACKETS_PER_SCAN]
        msg = scan(
            header=_header(store, ros1, group[-1][0]),
            packets=[pkt(stamp=_time(store, t), data=np.frombuffer(b, dtype=np.uint8)) for t, b in group],
        )
        out.append((group[-1][0] + 1_000_000, msg))
    return out


def write_bag(path: Path, form: str, pcap: Path, ping: bytes | None, extra: dict[str, tuple[str, Any]] | None = None) -> Path:
    """A bag in ``form`` with the pcap as VelodyneScan on /velodyne_packets and the ping on /sonar/raw.

    ROS 1 carries the ping as std_msgs/UInt8MultiArray, ROS 2 as waterline_msgs/msg/RawPacket."""
    ros1 = form == "ros1"
    store = _store(ros1)
    msgs: list[tuple[str, str, int, Any]] = [
        ("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", t, m) for t, m in _scans(store, ros1, pcap)
    ]
    if ping is not None:
        data = np.frombuffer(ping, dtype=np.uint8)
        if ros1:
            layout = store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
            msgs.append(
                (
                    "/sonar/raw",
                    "std_msgs/msg/UInt8MultiArray",
                    SONAR_T_NS,
                    store.types["std_msgs/msg/UInt8MultiArray"](layout=layout, data=data),
                )
            )
        else:
            msgs.append(
                (
                    "/sonar/raw",
                    "waterline_msgs/msg/RawPacket",
                    SONAR_T_NS,
                    store.types["waterline_msgs/msg/RawPacket"](stamp=_time(store, SONAR_T_NS), data=data),
                )
            )
    for topic, (msgtype, msg) in (extra or {}).items():
        msgs.append((topic, msgtype, SONAR_T_NS, msg))
    msgs.sort(key=lambda m: m[2])
    if ros1:
        bag = path.with_suffix(".bag")
        with Writer1(bag) as w:
            conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in dict((t, ty) for t, ty, _, _ in msgs).items()}
            for t, ty, ts, m in msgs:
                w.write(conns[t], ts, store.serialize_ros1(m, ty))
        return bag
    plugin = StoragePlugin.MCAP if form == "ros2_mcap_file" else StoragePlugin.SQLITE3
    with Writer2(path, version=9, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in dict((t, ty) for t, ty, _, _ in msgs).items()}
        for t, ty, ts, m in msgs:
            w.write(conns[t], ts, store.serialize_cdr(m, ty))
    if form == "ros2_dir_db3":
        return path
    (storage,) = [p for p in path.iterdir() if p.suffix in (".db3", ".mcap")]
    return storage


def _decode(*args: str) -> list[dict[str, Any]]:
    r = runner.invoke(app, ["decode", *args])
    assert r.exit_code == 0, r.output
    return [json.loads(line) for line in r.stdout.splitlines()]


def _map(tmp_path: Path) -> Path:
    path = tmp_path / "map.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "robots": {"usv": "usv", "auv1": "auv"},
                "topics": {"/velodyne_packets": "/usv/velodyne/packets", "/sonar/raw": "/auv1/oculus/raw"},
                "extrinsics": {"usv.velodyne": "0 0 1.8 0 0 0", "auv1.oculus": "0.6 0 0.1 0 0.1745 0"},
            }
        )
    )
    return path


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("lidar", sorted(PCAPS))
def test_import_round_trip_is_exact(form: str, lidar: str, real_dir: Path, tmp_path: Path) -> None:
    pcap = real_dir / PCAPS[lidar]
    ping_file = real_dir / "oculus_one_ping_8bit.raw"
    bag = write_bag(tmp_path / "bag", form, pcap, ping_file.read_bytes())
    out = tmp_path / "imported.mcap"
    r = runner.invoke(app, ["import", str(bag), "--out", str(out), "--map", str(_map(tmp_path))])
    assert r.exit_code == 0, r.output
    n_packets = sum(1 for _ in PcapReader(pcap, {2368}))
    assert json.loads(r.stdout)["units"] == {"/usv/velodyne/packets": n_packets, "/auv1/oculus/raw": 1}
    # every packet byte and receive time as in the pcap
    src = ReplaySource([out])
    got = [(m.log_time, m.data) for m in src if m.topic == "/usv/velodyne/packets"]
    assert got == [(d.timestamp_ns, d.payload) for d in PcapReader(pcap, {2368})]
    assert src.info.roles == {"usv": "usv", "auv1": "auv"} and src.info.extrinsics["usv.velodyne"].z == 1.8
    # the decoder sees the same scans, record for record
    assert _decode("velodyne", str(out)) == _decode("velodyne", str(pcap))
    assert _decode("oculus", str(out)) == _decode("oculus", str(ping_file))


def test_default_map_takes_the_velodyne_driver_topic(real_dir: Path, tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", "ros2_mcap_file", real_dir / PCAPS["vlp16"], ping=None)
    out = tmp_path / "imported.mcap"
    r = runner.invoke(app, ["import", str(bag), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert ReplaySource([out]).info.roles == {"usv": "usv"}
    assert _decode("velodyne", str(out)) == _decode("velodyne", str(real_dir / PCAPS["vlp16"]))


def test_unknown_types_are_listed_and_nothing_is_written(real_dir: Path, tmp_path: Path) -> None:
    store = _store(False)
    text = store.types["std_msgs/msg/String"](data="$VNYMR,...")
    bag = write_bag(
        tmp_path / "bag",
        "ros2_dir_db3",
        real_dir / PCAPS["vlp16"],
        real_dir.joinpath("oculus_one_ping_8bit.raw").read_bytes(),
        extra={"/imu/data": ("std_msgs/msg/String", text)},
    )
    m = yaml.safe_load(_map(tmp_path).read_text())
    m["topics"]["/imu/data"] = "/usv/imu/raw"
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(m))
    out = tmp_path / "imported.mcap"
    r = runner.invoke(app, ["import", str(bag), "--out", str(out), "--map", str(tmp_path / "map.yaml")])
    assert r.exit_code == 2 and "/imu/data (std_msgs/msg/String)" in r.output
    assert not list(tmp_path.glob("imported.mcap*"))


def test_bad_inputs_are_data_errors(tmp_path: Path) -> None:
    r = runner.invoke(app, ["import", str(tmp_path / "missing.bag"), "--out", str(tmp_path / "o.mcap")])
    assert r.exit_code == 2 and "no such bag" in r.output
    (tmp_path / "map.yaml").write_text("robots: {usv: usv}\ntopics: {/a: /auv9/oculus/raw}\n")
    (tmp_path / "x.bag").write_bytes(b"not a bag")
    r = runner.invoke(
        app, ["import", str(tmp_path / "x.bag"), "--out", str(tmp_path / "o.mcap"), "--map", str(tmp_path / "map.yaml")]
    )
    assert r.exit_code == 2 and "auv9" in r.output
    r = runner.invoke(app, ["import", str(tmp_path / "x.bag"), "--out", str(tmp_path / "o.mcap")])
    assert r.exit_code == 2 and "cannot read the bag" in r.output
    assert not list(tmp_path.glob("o.mcap*"))


def test_example_map_is_valid() -> None:
    from tools.bag_import import load_map

    m = load_map(Path(__file__).parent.parent / "tools" / "examples" / "bag_map.yaml")
    assert m.target("/velodyne_packets") == ("/usv/velodyne/packets", "usv") and m.robots["auv1"] == "auv"


def test_pose_topic_becomes_ground_truth(real_dir: Path, tmp_path: Path) -> None:
    store = _store(False)
    pose = store.types["geometry_msgs/msg/PoseStamped"](
        header=_header(store, False, SONAR_T_NS),
        pose=store.types["geometry_msgs/msg/Pose"](
            position=store.types["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
            orientation=store.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    bag = write_bag(
        tmp_path / "bag",
        "ros2_mcap_file",
        real_dir / PCAPS["vlp16"],
        ping=None,
        extra={"/rtk/pose": ("geometry_msgs/msg/PoseStamped", pose)},
    )
    (tmp_path / "map.yaml").write_text(
        yaml.safe_dump(
            {"robots": {"usv": "usv"}, "topics": {"/velodyne_packets": "/usv/velodyne/packets", "/rtk/pose": "/usv/ground_truth"}}
        )
    )
    out = tmp_path / "imported.mcap"
    r = runner.invoke(app, ["import", str(bag), "--out", str(out), "--map", str(tmp_path / "map.yaml")])
    assert r.exit_code == 0, r.output
    (gt,) = ReplaySource([out]).ground_truth("usv")
    assert gt.t_ns == SONAR_T_NS and gt.xyz == (1.0, 2.0, 0.0)
