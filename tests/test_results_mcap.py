"""results.mcap as Foxglove, rosbags and evo read it: TF over mission time, the estimate growing snapshot by
snapshot, sonar at the AUVs' depth, per-robot colours, odometry per robot; and the shipped layout."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from benchmarks.closure_hypotheses import final_maps
from drivers.replay import ReplaySource
from onboard_usv.outputs import read_tum
from tools.config import WaterlineConfig
from tools.mission_replay import run_replay
from tools.run_outputs import ReplayResult


@pytest.fixture(scope="module")
def replayed(short_mission: Path, tmp_path_factory: pytest.TempPathFactory) -> ReplayResult:
    cfg = WaterlineConfig()
    cfg = cfg.model_copy(update={"outputs": cfg.outputs.model_copy(update={"snapshot_s": 0.5})})
    return run_replay([short_mission], tmp_path_factory.mktemp("results") / "out", cfg)


def _decoded(path: Path) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with open(path, "rb") as f:
        for _, ch, msg, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=True):
            out[ch.topic].append((msg.log_time, dec))
    return out


def _cloud_points(msg: Any) -> np.ndarray:
    names = [f.name for f in msg.fields]
    assert names == ["x", "y", "z", "rgba"] and msg.point_step == 16
    return np.frombuffer(bytes(msg.data), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "<u4")])


def test_every_message_reads_in_rosbags_and_the_file_was_renamed_into_place(replayed: ReplayResult) -> None:
    path = replayed.out_dir / "results.mcap"
    assert path.is_file() and not path.with_name("results.mcap.part").exists()
    counts: dict[str, int] = defaultdict(int)
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
    assert counts == {t: len(v) for t, v in _decoded(path).items()}
    for topic in (
        "/tf",
        "/tf_static",
        "/usv/path",
        "/auv1/path",
        "/map/lidar",
        "/map/sonar/auv1",
        "/loop_closures",
        "/stats/auv1",
        "/stats/link",
        "/usv/odom",
        "/auv1/odom",
    ):
        assert counts.get(topic, 0) > 0, topic


def test_tf_covers_every_keyframe_and_the_recording_s_extrinsics(replayed: ReplayResult, short_mission: Path) -> None:
    msgs = _decoded(replayed.out_dir / "results.mcap")
    (static,) = msgs["/tf_static"]
    pairs = {(t.header.frame_id, t.child_frame_id) for t in static[1].transforms}
    extr = ReplaySource([short_mission]).info.extrinsics
    assert pairs == {(f"{k.split('.')[0]}/base_link", k.replace(".", "/")) for k in extr}
    tf_stamps: dict[str, list[float]] = defaultdict(list)
    for _, m in msgs["/tf"]:
        for t in m.transforms:
            frame = "map" if t.child_frame_id.split("/")[0] not in replayed.unmerged else f"{t.child_frame_id.split('/')[0]}/own"
            assert t.header.frame_id == frame
            tf_stamps[t.child_frame_id].append(t.header.stamp.sec + t.header.stamp.nanosec * 1e-9)
    for robot in replayed.trajectories:
        tum = read_tum(replayed.out_dir / "trajectories" / f"{robot}.tum")
        np.testing.assert_allclose(sorted(tf_stamps[f"{robot}/base_link"]), tum.stamp, atol=1e-6)


def test_paths_are_published_as_the_estimate_grew(replayed: ReplayResult) -> None:
    msgs = _decoded(replayed.out_dir / "results.mcap")
    for robot in replayed.trajectories:
        path = msgs[f"/{robot}/path"]
        times = [t for t, _ in path]
        lengths = [len(m.poses) for _, m in path]
        assert len(set(times)) >= 3 and times == sorted(times)
        assert lengths == sorted(lengths) and lengths[-1] == len(replayed.trajectories[robot])
        assert robot != "usv" or lengths[0] < lengths[-1]  # the USV keyframes the 4 s mission more than once
        assert all(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == t for t, m in path)


def test_sonar_points_sit_at_the_auv_s_depth_in_the_robot_s_colour(replayed: ReplayResult) -> None:
    msgs = _decoded(replayed.out_dir / "results.mcap")
    depths = {np.float32(k.z) for k in replayed.result.auv_keyframes["auv1"] if len(k.points)}
    assert depths and 0.0 not in depths
    _, final = msgs["/map/sonar/auv1"][-1]
    pts = _cloud_points(final)
    assert len(pts) > 0 and set(pts["z"].tolist()) == {float(d) for d in depths}
    lidar = _cloud_points(msgs["/map/lidar"][-1][1])
    assert len(lidar) > 0 and np.all(lidar["z"] == 0.0)
    assert len(set(pts["rgba"])) == 1 and len(set(lidar["rgba"])) == 1 and pts["rgba"][0] != lidar["rgba"][0]
    assert all(p & 0xFF == 0xFF for p in (int(pts["rgba"][0]), int(lidar["rgba"][0])))  # opaque


def test_the_final_maps_read_back_for_the_hypothesis_diagnostic(replayed: ReplayResult) -> None:
    """benchmarks.closure_hypotheses reads the last map clouds of a run's results.mcap (x, y) as they were written."""
    msgs = _decoded(replayed.out_dir / "results.mcap")
    maps = final_maps(replayed.out_dir / "results.mcap")
    assert set(maps) == {t for t in msgs if t.startswith("/map/")}
    for topic, xy in maps.items():
        last = _cloud_points(msgs[topic][-1][1])
        np.testing.assert_array_equal(xy, np.column_stack([last["x"], last["y"]]).astype(np.float64))
    assert len(maps["/map/lidar"]) > 0 and len(maps["/map/sonar/auv1"]) > 0


def test_odometry_per_robot_holds_the_final_trajectory(replayed: ReplayResult) -> None:
    msgs = _decoded(replayed.out_dir / "results.mcap")
    for robot in replayed.trajectories:
        tum = read_tum(replayed.out_dir / "trajectories" / f"{robot}.tum")
        odom = [m for _, m in msgs[f"/{robot}/odom"]]
        assert [o.child_frame_id for o in odom] == [f"{robot}/base_link"] * len(tum)
        np.testing.assert_allclose([o.header.stamp.sec + o.header.stamp.nanosec * 1e-9 for o in odom], tum.stamp, atol=1e-6)
        np.testing.assert_allclose(
            [(o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z) for o in odom], tum.xyz, atol=1e-9
        )


def test_statistics_follow_the_run_and_end_at_its_metrics(replayed: ReplayResult) -> None:
    msgs = _decoded(replayed.out_dir / "results.mcap")
    stats = [m for _, m in msgs["/stats/auv1"]]
    link = [m for _, m in msgs["/stats/link"]]
    assert len(stats) == len(link) == len(msgs["/usv/path"])
    heard = [m.bytes_heard for m in link]
    assert heard == sorted(heard) and heard[-1] > 0
    m = replayed.metrics
    assert stats[-1].messages_received == m["messages_received"]["auv1"]
    assert stats[-1].keyframes_received == m["auvs"]["auv1"]["keyframes_received"]
    assert stats[-1].link_bytes_sent == m["auvs"]["auv1"]["link"]["bytes_sent"]
    assert link[-1].frames_heard == m["auvs"]["auv1"]["link"]["delivered"]
    assert m["link_source"] == "simulated"


def test_the_shipped_layout_is_the_one_the_code_builds() -> None:
    from tools.foxglove.layout import SHIPPED, SHIPPED_ROBOTS, layout_json

    assert SHIPPED.read_text() == layout_json(SHIPPED_ROBOTS[0], SHIPPED_ROBOTS[1:]) + "\n"
    text = json.dumps(json.loads(SHIPPED.read_text()))
    for topic in (
        "/map/lidar",
        "/map/sonar/auv1",
        "/usv/path",
        "/loop_closures",
        "/stats/link.bytes_heard",
        "/stats/auv1.closures_kept",
    ):
        assert topic in text
    for robot in SHIPPED_ROBOTS:
        assert f'"followTf": "{robot}/base_link"' in text
    layout = json.loads(SHIPPED.read_text())  # the app's form: every panel of the tree has its config

    def panels(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    tabs = [t["layout"] for p in panels(layout["layout"]) if p.startswith("Tab!") for t in layout["configById"][p]["tabs"]]
    assert set(panels(layout["layout"])) | set(tabs) == set(layout["configById"])


def test_the_rendered_view_draws_the_latest_map_messages(replayed: ReplayResult, tmp_path: Path) -> None:
    from tools.foxglove.render import main, read_view

    path = replayed.out_dir / "results.mcap"
    decoded = _decoded(path)
    view = read_view(path)
    lidar = _cloud_points(decoded["/map/lidar"][-1][1])
    assert len(view.clouds["/map/lidar"][0]) == len(lidar)
    np.testing.assert_allclose(view.clouds["/map/lidar"][0], np.column_stack([lidar["x"], lidar["y"]]))
    assert "/usv/path" in view.paths and np.all(np.isfinite(view.paths["/usv/path"]))
    early = read_view(path, at_s=0.0)  # the first snapshot: no more than the end shows
    assert len(early.clouds.get("/map/lidar", (np.zeros((0, 2)),))[0]) <= len(lidar)
    out = tmp_path / "view.png"
    main([str(path), "--out", str(out)])
    assert out.is_file() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_orientations_are_the_extrinsic_xyz_euler_angles() -> None:
    from scipy.spatial.transform import Rotation

    from tools.results_mcap import _quat

    rng = np.random.default_rng(0)
    for rpy in [(0.0, 0.0, 0.0), (0.0, 0.0, np.pi), (np.pi, 0.0, -2.0), *rng.uniform(-np.pi, np.pi, (20, 3))]:
        q = _quat(*map(float, rpy))
        want = Rotation.from_euler("xyz", rpy).as_quat()
        got = np.array([q.x, q.y, q.z, q.w])
        assert np.allclose(got, want, atol=1e-12) or np.allclose(got, -want, atol=1e-12)


def test_the_view_filters_each_keyframe_s_contacts_once(replayed: ReplayResult) -> None:
    from tools.estimate_view import estimate_view

    res, o = replayed.result, WaterlineConfig().outputs
    memo: dict = {}
    first = estimate_view(res, o, memo)
    with_points = {(r, k.index) for r, kfs in res.auv_keyframes.items() for k in kfs if len(k.points)}
    assert set(memo) == with_points
    kept = {key: id(v) for key, v in memo.items()}
    again, fresh = estimate_view(res, o, memo), estimate_view(res, o)
    assert {key: id(v) for key, v in memo.items()} == kept  # reused, not filtered again
    for view in (again, fresh):
        for robot in res.auv_keyframes:
            np.testing.assert_array_equal(view.sonar_points[robot], first.sonar_points[robot])
            np.testing.assert_array_equal(view.sonar_map[robot], first.sonar_map[robot])
    assert sum(len(p) for p in first.sonar_points.values()) < sum(
        len(k.points) for kfs in res.auv_keyframes.values() for k in kfs
    )


def test_snapshots_come_less_often_once_the_estimate_outgrows_snapshot_poses() -> None:
    from types import SimpleNamespace

    from drivers.source import RawMessage
    from tools.results_mcap import Snapshots

    outputs = WaterlineConfig().outputs.model_copy(update={"snapshot_s": 1.0, "snapshot_poses": 100})
    taken: list[int] = []

    class Publisher:
        cfg = outputs

        def snapshot(self, res: Any, t_ns: int, link: Any, stats: Any) -> Any:
            taken.append(t_ns)
            poses = 40 * len(taken)  # the estimate grows by 40 poses a snapshot
            return SimpleNamespace(
                trajectories={
                    "usv": SimpleNamespace(stamp=np.zeros(poses // 2)),
                    "auv1": SimpleNamespace(stamp=np.zeros(poses - poses // 2)),
                }
            )

    snaps = Snapshots("usv", lambda: None, Publisher())  # type: ignore[arg-type]
    for t in range(0, 60_001, 10):  # a USV unit every 10 ms for 60 s
        snaps.write(RawMessage("/usv/imu/raw", b"", t * 1_000_000))
    gaps = np.diff(taken) / 1e9
    poses = 40 * np.arange(1, len(taken))
    assert gaps == pytest.approx(np.maximum(1.0, poses / 100), abs=0.011)  # the next unit at or after it is due
    assert gaps[0] == pytest.approx(1.0, abs=0.011) and gaps[-1] > 5.0
