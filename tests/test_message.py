"""Keyframe message: exact binary and JSON round trips, the bearing table codec, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.errors import FrameError
from protocol.geometry import Extrinsic, rotation_rpy
from protocol.message import (
    KeyframeMessage,
    SonarGeometry,
    decode_bearings,
    decode_message,
    encode_bearings,
    encode_message,
    message_from_json,
    message_to_json,
)

REAL_PING = Path(__file__).parent / "data" / "real" / "oculus_one_ping_8bit.raw"
EXAMPLE = Path(__file__).parents[1] / "tools" / "examples" / "keyframe_message.json"


def real_bearings() -> np.ndarray:
    """The int16 centidegree bearing table of the real Oculus ping (offset 122, nBeams at offset 108)."""
    data = REAL_PING.read_bytes()
    n = int.from_bytes(data[108:110], "little")
    return np.frombuffer(data, "<i2", count=n, offset=122).astype(np.int64)


finite = st.floats(-1e4, 1e4, allow_nan=False)
angle = st.floats(-math.pi, math.pi)


@st.composite
def messages(draw: st.DrawFn) -> KeyframeMessage:
    n = draw(st.integers(1, 600))
    start = draw(st.integers(-16000, 0))
    steps = draw(st.lists(st.integers(0, 60), min_size=n - 1, max_size=n - 1))
    cd = np.concatenate([[start], start + np.cumsum(steps, dtype=np.int64)]) if n > 1 else np.array([start])
    cd = np.clip(cd, -32768, 32767)
    a = np.array(draw(st.lists(st.floats(-3, 3), min_size=9, max_size=9))).reshape(3, 3)
    ext = Extrinsic(*draw(st.tuples(finite, finite, finite, angle, angle, angle)))
    sonar = SonarGeometry.from_centidegrees(cd, draw(st.floats(1e-4, 1.0)), draw(st.integers(0, 65535)), ext)
    return KeyframeMessage(
        robot_id=draw(st.integers(0, 255)),
        keyframe_index=draw(st.integers(0, 2**32 - 1)),
        stamp=draw(st.floats(0, 4e9)),
        pose=draw(st.tuples(finite, finite, finite, angle, angle, angle)),
        covariance=a @ a.T,
        contacts=draw(st.binary(max_size=3000)),
        sonar=sonar,
    )


@settings(max_examples=150, deadline=None)
@given(messages())
def test_binary_and_json_round_trips_are_exact(msg: KeyframeMessage) -> None:
    data = encode_message(msg)
    assert decode_message(data) == msg
    assert message_from_json(json.loads(json.dumps(message_to_json(msg)))) == msg
    assert encode_message(decode_message(data)) == data


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_raise_only_frame_error(data: bytes) -> None:
    try:
        decode_message(data)
    except FrameError:
        pass


def test_truncations_and_bit_flips_of_a_real_message_raise_frame_error_or_decode() -> None:
    msg = KeyframeMessage(
        2, 5, 1.7e9, (1, 2, 3, 0, 0, 1), np.eye(3), b"\x01" * 40, SonarGeometry.from_centidegrees(real_bearings(), 0.003, 703)
    )
    data = encode_message(msg)
    for cut in range(len(data)):
        with pytest.raises(FrameError):
            decode_message(data[:cut])
    rng = np.random.default_rng(0)
    for _ in range(300):
        b = bytearray(data)
        b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
        try:
            decode_message(bytes(b))
        except FrameError:
            pass


def test_real_bearing_table_is_lossless_and_small() -> None:
    cd = real_bearings()
    assert cd.size == 256 and cd[0] == -3000 and cd[-1] == 3000
    blob = encode_bearings(cd)
    assert np.array_equal(decode_bearings(blob), cd)
    assert len(blob) < 100  # 512 bytes as raw int16
    geo = SonarGeometry.from_centidegrees(cd, 0.002842, 703)
    assert np.array_equal(geo.bearings_centideg, cd)
    assert math.isclose(geo.bearings_rad[0], math.radians(-30.0))


@pytest.mark.parametrize("table", [[0], [5, -7], [-32768, 32767, -32768], list(range(-6400, 6401, 25))])
def test_bearing_table_edge_cases(table: list[int]) -> None:
    assert decode_bearings(encode_bearings(table)).tolist() == table


def test_bad_bearing_blobs_raise() -> None:
    for blob in (b"", b"\x07abc", b"\x00\x04\x00", b"\x00\x02\x00\x00", b"\x01\xff\xff\xff", b"\x02garbage"):
        with pytest.raises(FrameError):
            decode_bearings(blob)


def test_fields_are_rounded_to_wire_precision_and_validated() -> None:
    geo = SonarGeometry((math.radians(10.004),), 0.1, 10)
    assert geo.bearings_centideg.tolist() == [1000]
    msg = KeyframeMessage(1, 1, 1.7e9 + 0.123456, (0.1, 0, 0, 0, 0, 0), np.diag([1.0, 2.0, 3.0]), b"", geo)
    assert msg.pose[0] == float(np.float32(0.1)) and msg.stamp == 1.7e9 + 0.123456
    assert msg.pose_se2 == (msg.pose[0], 0.0, 0.0)
    for bad in (
        dict(robot_id=256),
        dict(keyframe_index=-1),
        dict(stamp=math.nan),
        dict(pose=(0, 0, 0)),
        dict(covariance=[[1, 1, 0], [0, 1, 0], [0, 0, 1]]),
        dict(covariance=-np.eye(3)),
        dict(contacts="text"),
    ):
        kw = dict(robot_id=1, keyframe_index=1, stamp=0.0, pose=(0,) * 6, covariance=np.eye(3), contacts=b"", sonar=geo) | bad
        with pytest.raises(FrameError):
            KeyframeMessage(**kw)
    with pytest.raises(FrameError):
        SonarGeometry((), 0.1, 10)
    with pytest.raises(FrameError):
        SonarGeometry((0.0,), 0.0, 10)
    with pytest.raises(FrameError):
        SonarGeometry((7.0,), 0.1, 10)  # 401 deg leaves int16 centidegrees


def test_cells_to_points_follow_the_bearing_convention() -> None:
    geo = SonarGeometry.from_centidegrees([-3000, 0, 3000], 0.5, 100)
    pts = geo.cells_to_points([[10, 1], [10, 2], [0, 0]])
    np.testing.assert_allclose(pts, [[5.0, 0.0], [5 * math.cos(math.pi / 6), -2.5], [0.0, 0.0]], atol=1e-9)


def test_example_file_with_cells_round_trips_through_the_contacts_codec() -> None:
    doc = json.loads(EXAMPLE.read_text())
    msg = message_from_json(doc)
    assert msg.robot_id == 1 and msg.sonar.n_beams == 256 and msg.sonar.n_ranges == 703
    out = message_to_json(msg, cells=True)
    assert out["contacts"] == doc["contacts"]
    assert out["sonar"]["bearings_centideg"] == doc["sonar"]["bearings_centideg"]
    assert message_from_json(out) == msg == decode_message(encode_message(msg))
    assert message_from_json(message_to_json(msg)) == msg  # the base64 form carries the same blob


def test_json_alternatives_and_errors() -> None:
    base = message_to_json(
        KeyframeMessage(1, 2, 3.0, (0,) * 6, np.eye(3), b"xy", SonarGeometry.from_centidegrees([-100, 0, 100], 0.01, 50))
    )
    deg = json.loads(json.dumps(base))
    deg["sonar"]["bearings_deg"] = [-1.0, 0.0, 1.0]
    del deg["sonar"]["bearings_centideg"]
    deg["sonar"]["extrinsic"] = "0 0 0 0 0 0"
    deg["pose"] = [0, 0, 0, 0, 0, 0]
    deg["seq"] = 99
    assert message_from_json(deg) == message_from_json(base)
    for mutate in (
        lambda d: d.pop("stamp"),
        lambda d: d.update(extra=1),
        lambda d: d.update(contacts={"base64": "!!"}),
        lambda d: d.update(contacts=[1, 2]),
        lambda d: d["sonar"].update(bearings_rad=[0.0]),
        lambda d: d.update(pose={"x": 1}),
        lambda d: d.update(robot_id="one"),
    ):
        d = json.loads(json.dumps(base))
        mutate(d)
        with pytest.raises(FrameError):
            message_from_json(d)


def test_the_horizontal_ray_of_a_tilted_fan_is_found_and_clipped_to_the_fan() -> None:
    """A fan tilted 10 deg down on a level body has its horizontal ray 10 deg above its axis; a contact there lies
    at its full range on the level plane (elevation 0 puts it cos 10 deg as far). Tilted 30 deg down, the fan's
    top edge (20 deg below the horizontal) is the nearest it has; a body pitched 5 deg up brings the horizontal
    5 deg nearer the axis."""
    bearings = tuple(math.radians(d) for d in (-40.0, 0.0, 40.0))
    level = np.eye(3)
    tilt10 = SonarGeometry(bearings, 0.1, 200, Extrinsic(0.6, 0.0, 0.1, 0.0, math.radians(10.0), 0.0))
    cells = np.array([[100, 0], [100, 1], [100, 2]])
    e = tilt10.horizontal_elevations(cells, level, math.radians(10.0))
    pts = tilt10.body_points(cells, e)
    np.testing.assert_allclose(pts[:, 2], 0.1, atol=1e-6)  # every ray level: at the sonar's own height
    np.testing.assert_allclose(np.hypot(pts[:, 0] - 0.6, pts[:, 1]), 10.0, atol=1e-6)
    assert e[1] == pytest.approx(math.radians(10.0), abs=1e-7)
    assert e[0] == pytest.approx(e[2]) and 0.0 < e[0] < e[1]  # off the axis the horizontal ray is nearer it
    centre = tilt10.body_points(cells[1:2])
    assert centre[0, 0] - 0.6 == pytest.approx(10.0 * math.cos(math.radians(10.0)), abs=1e-6)

    tilt30 = SonarGeometry(bearings, 0.1, 200, Extrinsic(pitch=math.radians(30.0)))
    assert tilt30.horizontal_elevations(cells[1:2], level, math.radians(10.0))[0] == pytest.approx(math.radians(10.0))
    nose_up = rotation_rpy(0.0, math.radians(-5.0), 0.0)
    e_up = tilt10.horizontal_elevations(cells[1:2], nose_up, math.radians(10.0))[0]
    assert e_up == pytest.approx(math.radians(5.0), abs=1e-7)
    ray = nose_up @ (tilt10.body_points(cells[1:2], e_up)[0] - np.array([0.6, 0.0, 0.1]))
    assert ray[2] == pytest.approx(0.0, abs=1e-6)  # the extrinsic is float32 on the wire
