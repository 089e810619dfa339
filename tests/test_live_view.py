"""The live view: a Foxglove WebSocket client on loopback receives the estimate's snapshots while a replay runs."""

from __future__ import annotations

import json
import struct
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from websockets.sync.client import connect

from protocol.errors import ConfigError
from tools.config import WaterlineConfig
from tools.live_view import LiveView
from tools.mission_replay import run_replay

KINDS = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "/usv/path": "nav_msgs/msg/Path",
    "/auv1/path": "nav_msgs/msg/Path",
    "/map/lidar": "sensor_msgs/msg/PointCloud2",
    "/map/sonar/auv1": "sensor_msgs/msg/PointCloud2",
    "/loop_closures": "visualization_msgs/msg/MarkerArray",
    "/stats/auv1": "waterline_msgs/msg/AuvStats",
    "/stats/link": "waterline_msgs/msg/LinkUse",
}


@pytest.mark.slow
def test_a_websocket_client_receives_every_kind_of_snapshot_message(short_mission: Path, tmp_path: Path) -> None:
    cfg = WaterlineConfig()
    cfg = cfg.model_copy(update={"outputs": cfg.outputs.model_copy(update={"snapshot_s": 0.5})})
    view = LiveView("127.0.0.1", 0)
    subscribed = threading.Event()

    class AfterTheFirstSnapshot:
        """The view, holding the replay after its first snapshot until the client has subscribed (a 4 s mission
        replays in about a second, which could otherwise end before the subscription lands)."""

        port = view.port

        def put(self, msg: Any) -> None:
            view.put(msg)
            if msg.topic == "/stats/link":  # the last message of a snapshot
                subscribed.wait(30)

        def close(self) -> None:
            view.close()

    channels: dict[int, dict[str, Any]] = {}
    received: dict[str, Any] = {}
    decoders = DecoderFactory()
    protocols = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # the SDK's subprotocol, then the older name
    with connect(f"ws://127.0.0.1:{view.port}", subprotocols=protocols, open_timeout=10) as ws:  # type: ignore[arg-type]
        assert json.loads(ws.recv(timeout=10))["op"] == "serverInfo"
        errors: list[BaseException] = []

        def replay() -> None:
            try:
                run_replay([short_mission], tmp_path / "out", cfg, view=[AfterTheFirstSnapshot()])
            except BaseException as e:  # noqa: BLE001 - reported by the test thread
                errors.append(e)

        worker = threading.Thread(target=replay, daemon=True)
        worker.start()
        while set(received) != set(KINDS):
            frame = ws.recv(timeout=120)
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        channels[ch["id"]] = ch
                        subs.append({"id": ch["id"], "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    threading.Timer(0.5, subscribed.set).start()  # the server takes the subscription in its own time
                continue
            assert frame[0] == 0x01  # message data: subscription id, log time, payload
            sub, _t_ns = struct.unpack_from("<IQ", frame, 1)
            ch = channels[sub]
            if ch["topic"] in KINDS and ch["topic"] not in received:
                assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg" and ch["schemaName"] == KINDS[ch["topic"]]
                decode = decoders.decoder_for(
                    "cdr", Schema(id=sub, name=ch["schemaName"], encoding="ros2msg", data=ch["schema"].encode())
                )
                assert decode is not None
                received[ch["topic"]] = decode(bytes(frame[13:]))
        worker.join(timeout=120)
    assert not errors and not worker.is_alive()
    assert received["/tf"].transforms and received["/usv/path"].poses
    assert received["/stats/auv1"].robot == "auv1"
    assert (tmp_path / "out" / "results.mcap").is_file()


def test_a_busy_port_is_a_clear_error() -> None:
    first = LiveView("127.0.0.1", 0)
    try:
        with pytest.raises(ConfigError, match="cannot serve"):
            LiveView("127.0.0.1", first.port)
    finally:
        first.close()


def test_without_foxglove_sdk_the_view_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'waterline-slam\[view\]'"):
        LiveView("127.0.0.1", 0)
