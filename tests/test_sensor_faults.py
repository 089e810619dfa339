"""Sensor faults on the AUV and USV halves: each is survived, counted and logged, and the estimate recovers.

The AUV units are synthetic wire bytes from the real drivers' encoders (a vehicle going east at 0.5 m/s,
DVL 4 Hz, IMU 10 Hz, depth 5 Hz, sonar 2 Hz); the LiDAR packets are the real VLP-32C capture.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from drivers import mavlink_depth, nortek, oculus, vectornav
from drivers.pcap import read_udp
from drivers.source import RawMessage, RobotInfo
from drivers.velodyne import RevolutionAssembler
from onboard_auv.config import AuvConfig
from onboard_auv.pipeline import AuvPipeline
from onboard_usv.config import UsvConfig
from onboard_usv.pipeline import UsvPipeline
from protocol.config import FrameConfig
from protocol.frames import initial_sequence
from tools.run_outputs import _auv_metrics

T0 = 1_750_000_000.0  # UNIX seconds of the synthetic mission's start
SPEED = 0.5  # m/s east
BEARINGS = np.radians(np.linspace(-65, 65, 64))


def _ping(t: float, k: int, blank: bool) -> bytes:
    img = np.zeros((200, 64), np.uint8)
    if not blank:
        img[:] = 8
        img[120:124, 20:30] = 200  # a wall
    return oculus.encode_simple_ping(img, BEARINGS, 0.05, ping_id=k, range_m=10.0, ping_start_time=t)


def auv_units(
    duration: float,
    *,
    no_lock: tuple[float, float] = (0.0, 0.0),
    yaw_ned_deg: Callable[[float], float] = lambda t: 90.0,
    blank: tuple[float, float] = (0.0, 0.0),
    silent: tuple[float, float] = (0.0, 0.0),
) -> Iterator[RawMessage]:
    """Wire units of a straight run east; DVL without lock, IMU heading and blank pings as asked (mission s)."""
    events = [(t, "dvl") for t in np.arange(0, duration, 0.25)] + [(t, "imu") for t in np.arange(0, duration, 0.1)]
    events += [(t, "depth") for t in np.arange(0, duration, 0.2)] + [(t, "sonar") for t in np.arange(0, duration, 0.5)]
    for k, (t, kind) in enumerate(sorted(events)):
        if silent[0] <= t < silent[1]:
            continue
        stamp = T0 + t
        if kind == "dvl":
            lock = not (no_lock[0] <= t < no_lock[1])
            data = nortek.encode_df21(
                serial=1,
                stamp_unix=stamp,
                vel_xyz=np.array([SPEED, 0.0, 0.0]) if lock else np.full(3, -32.768),
                valid=lock,
                dist_beam=np.full(4, 5.0),
            )
            topic = "dvl/raw"
        elif kind == "imu":
            data = vectornav.encode_binary(
                {
                    "common.time_startup": int(t * 1e9) + 1,
                    "common.ypr": (yaw_ned_deg(t), 0.0, 0.0),
                    "common.angular_rate": (0.0, 0.0, 0.0),
                }
            )
            topic = "imu/raw"
        elif kind == "depth":
            data = mavlink_depth.encode_scaled_pressure2(int(t * 1e3), 1013.25 + 2.0 * 100.5, 0.0, 1500, seq=k % 256)
            topic = "mavlink/raw"
        else:
            data = _ping(t, k, blank[0] <= t < blank[1])
            topic = "oculus/raw"
        yield RawMessage(f"/auv1/{topic}", data, int(round(stamp * 1e9)))


def run_auv(
    units: Iterator[RawMessage], probe: Callable[[float, AuvPipeline], None] | None = None
) -> tuple[AuvPipeline, list[RawMessage]]:
    pipe = AuvPipeline("auv1", 1, RobotInfo({"auv1": "auv"}), AuvConfig(), FrameConfig())
    frames = []
    for u in units:
        frames += pipe.process(u)
        if probe is not None:
            probe(u.log_time * 1e-9 - T0, pipe)
    return pipe, frames


def test_dvl_without_bottom_lock_for_60_s(caplog: pytest.LogCaptureFixture) -> None:
    trace: dict[float, tuple[float, float]] = {}

    def probe(t: float, p: AuvPipeline) -> None:
        if p.ekf.time is not None:
            trace[round(t, 2)] = (p.ekf.pose()[0], float(p.ekf.covariance_xy_yaw()[0, 0]))

    with caplog.at_level(logging.WARNING, logger="onboard_auv.pipeline"):
        pipe, frames = run_auv(auv_units(150.0, no_lock=(40.0, 100.0)), probe)
    st = pipe.stats
    assert st.dvl_lock_losses == 1 and st.dvl_longest_outage_s == pytest.approx(60.0, abs=0.3)
    assert st.dvl_invalid == 240 and pipe.ekf.stats.dvl_invalid == 240
    assert any("lost bottom lock" in r.message for r in caplog.records)
    assert any("regained bottom lock" in r.message and "60.0 s" in r.message for r in caplog.records)
    x = {t: v[0] for t, v in trace.items()}
    var = {t: v[1] for t, v in trace.items()}
    assert var[99.75] > 20 * var[39.75]  # the covariance grows while dead reckoning without velocity
    assert abs(x[99.75] - SPEED * 99.75) < 2.0  # the constant-velocity prediction carries the pose through
    assert abs(x[100.25] - x[99.75]) < 0.5  # no jump at recovery
    assert var[100.25] < var[99.75]  # velocity observed again: the correlated position uncertainty contracts
    assert (var[149.75] - var[100.25]) / 49.5 < 0.1 * (var[99.75] - var[39.75]) / 60.0  # and grows far slower
    assert abs(x[149.75] - SPEED * 149.75) < 2.0
    assert frames and st.keyframes >= 20


def test_imu_yaw_jump_is_counted_logged_and_followed(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="onboard_auv.pipeline"):
        pipe, _ = run_auv(auv_units(30.0, yaw_ned_deg=lambda t: 90.0 if t < 15.0 else 135.0))
    assert pipe.stats.imu_yaw_jumps == 1
    assert any("IMU heading jumped by -45.0 deg" in r.message for r in caplog.records)
    assert _auv_metrics(pipe, 30.0)["heading"]["restarts"] == 1  # the gyro-compass heading starts again at the jump
    yaw = pipe.ekf.pose()[5]
    assert yaw == pytest.approx(np.radians(-45.0), abs=np.radians(2.0))  # ENU yaw of NED heading 135 deg
    assert np.all(np.isfinite(pipe.ekf.state)) and np.all(np.isfinite(pipe.ekf.covariance))


def test_blank_sonar_pings_give_keyframes_without_contacts(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="onboard_auv.pipeline"):
        pipe, _ = run_auv(auv_units(60.0, blank=(20.0, 40.0)))
    assert pipe.stats.blank_pings == 40 and pipe.stats.units["oculus"] == 120
    during = [k for k in pipe.keyframes if T0 + 20.6 <= k.message.stamp < T0 + 39.4]
    others = [
        k for k in pipe.keyframes if T0 + 1.0 <= k.message.stamp < T0 + 19.4 or k.message.stamp >= T0 + 40.6
    ]  # the first has no ping yet
    assert during and all(k.n_contacts == 0 for k in during)
    assert others and all(k.n_contacts > 0 for k in others)
    msgs = [r.message for r in caplog.records]
    assert sum("blank sonar ping" in m for m in msgs) == 1 and sum("sonar data back" in m and "40 blank" in m for m in msgs) == 1


def test_silent_auv_comes_back_and_the_usv_keeps_its_chain() -> None:
    pipe, frames = run_auv(auv_units(200.0, silent=(60.0, 180.0)))  # 120 s without a single unit
    assert pipe.keyframes[-1].message.stamp > T0 + 180.0
    usv = UsvPipeline("usv", RobotInfo({"usv": "usv", "auv1": "auv"}), UsvConfig(), FrameConfig(), {1: "auv1"})
    for f in frames:  # delivered at their send time + 1 s
        usv.process(RawMessage("/usv/modem/rx", f.data, f.log_time + 10**9))
    chain = usv.auvs.chains["auv1"]
    assert [k.index for k in chain] == [k.message.keyframe_index for k in pipe.keyframes]
    assert any(b.stamp - a.stamp > 100.0 for a, b in zip(chain, chain[1:]))
    assert usv.auvs.reassembler.stats.messages == len(pipe.keyframes) and usv.auvs.stats.messages_rejected == 0
    assert usv.graph.odometry_chain("auv1") is not None
    assert len(usv.revisits["auv1"].places["auv1"]) == len(chain)  # every keyframe also offered for its own revisits
    assert usv.between == {}  # usv.inter_auv is off by default


def test_rebooted_auv_sequence_numbers_stay_ahead() -> None:
    """After a reboot the AUV numbers its frames from the clock, so a keyed USV does not take them for replays."""
    first, f1 = run_auv(auv_units(20.0))
    second, f2 = run_auv(RawMessage(u.topic, u.data, u.log_time + 30 * 10**9) for u in auv_units(20.0))  # rebooted 30 s later
    seq = [int.from_bytes(f.data[2:6], "little") for f in (*f1, *f2)]
    assert seq[0] == initial_sequence(T0) and all(b >= a for a, b in zip(seq, seq[1:]))
    assert min(seq[len(f1) :]) > max(seq[: len(f1)])


def test_dropped_lidar_packets_are_counted_and_the_usv_continues(real_dir, caplog: pytest.LogCaptureFixture) -> None:  # type: ignore[no-untyped-def]
    packets = [(t, d) for t, _, d in read_udp(real_dir / "vlp32c_nebula_5scans.pcap") if len(d) == 1206]
    clean = RevolutionAssembler()
    n_clean = sum(len(clean.feed(d, t)) for t, d in packets)
    keep = np.random.default_rng(5).random(len(packets)) > 0.3
    kept = np.flatnonzero(keep)
    dropped_inside = int((~keep[kept[0] : kept[-1] + 1]).sum())
    usv = UsvPipeline("usv", RobotInfo({"usv": "usv"}), UsvConfig(), FrameConfig(), {})
    with caplog.at_level(logging.DEBUG, logger="drivers.velodyne"):
        for (t, d), k in zip(packets, keep, strict=True):
            if k:
                usv.process(RawMessage("/usv/velodyne/packets", d, t))
        usv.finish()  # end of input: packets still in the decode batch are decoded
    lost = usv.lidar.assembler.missing_packets - clean.missing_packets  # the capture itself has gaps between scans
    assert abs(lost - dropped_inside) <= 3 + 0.05 * dropped_inside
    assert usv.lidar.assembler.stats.accepted == len(kept) and usv.lidar.assembler.stats.rejected == 0
    assert usv.lidar.scans >= n_clean - 2 and len(usv.lidar.keyframes) >= 1
    assert any("packet(s) missing" in r.message for r in caplog.records)
