"""The shared acoustic channel: TDMA bandwidth split, sender queues, drops by age, range effects, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.errors import ConfigError
from tools.link import SharedChannel
from tools.link_config import LinkConfig

QUIET = LinkConfig(loss_range_m=0.0)  # no loss at all: the timing alone
FRAME = bytes(100)  # 0.16 s at 5 kbit/s


def _saturate(n_auvs: int, duration_s: float, cfg: LinkConfig = QUIET) -> SharedChannel:
    """Every AUV offers a frame every 0.05 s (16 kbit/s, more than the channel carries)."""
    robots = [f"auv{i + 1}" for i in range(n_auvs)]
    ch = SharedChannel(cfg, robots, np.random.default_rng(0))
    for t in np.arange(0.0, duration_s, 0.05):
        for r in robots:
            ch.send(r, FRAME, float(t), 50.0)
    return ch


def test_bandwidth_is_split_between_the_auvs() -> None:
    duration = 400.0
    per_auv = {}
    for n in (1, 2, 4):
        ch = _saturate(n, duration)
        got = ch.deliver_until(duration)
        bytes_by = [sum(len(f) for _, rr, f in got if rr == r) for r in ch.robots]
        assert max(bytes_by) - min(bytes_by) <= 9 * len(FRAME)  # equal shares, up to the last slot
        per_auv[n] = float(np.mean(bytes_by)) * 8 / duration
    # a slot carries floor((2.0 - 0.5) / 0.16) = 9 frames: 9 * 800 bit per slot of each N * 2 s cycle
    for n, bps in per_auv.items():
        assert bps == pytest.approx(9 * 800 / (2.0 * n), rel=0.02)
    assert per_auv[2] == pytest.approx(per_auv[1] / 2, rel=0.02) and per_auv[4] == pytest.approx(per_auv[1] / 4, rel=0.02)


def test_frames_wait_for_their_own_slot_and_keep_their_order() -> None:
    ch = SharedChannel(QUIET, ["auv1", "auv2"], np.random.default_rng(0))
    # auv2's slots are [2, 4) + 4k; it sends at t = 0.3 (auv1's slot): waits for 2.0
    end = ch.send("auv2", FRAME, 0.3, 0.0)
    assert end == pytest.approx(2.16)
    ends = [ch.send("auv1", bytes([i]) * 100, 0.3, 0.0) for i in range(12)]
    assert all(e is not None for e in ends)
    starts = np.array(ends) - 0.16
    # 0.3 .. 1.5 holds 7 frames (the 8th would end after 1.5 = slot end - guard); the next 5 from t = 4
    np.testing.assert_allclose(starts[:7], 0.3 + 0.16 * np.arange(7))
    np.testing.assert_allclose(starts[7:], 4.0 + 0.16 * np.arange(5))
    got = ch.deliver_until(1e9)
    assert [f[0] for _, r, f in got if r == "auv1"] == list(range(12))
    s = ch.as_dict()["auv1"]
    assert s["sent"] == 12 and s["dropped_age"] == 0 and s["wait_s_max"] == pytest.approx(starts[-1] - 0.3)


def test_an_overloaded_queue_drops_by_age_and_counts() -> None:
    cfg = QUIET.model_copy(update={"max_age_s": 10.0})
    ch = _saturate(2, 200.0, cfg)
    offered = len(np.arange(0.0, 200.0, 0.05))
    for s in ch.as_dict().values():
        assert s["sent"] + s["dropped_age"] == offered
        assert s["dropped_age"] > offered / 2 and s["wait_s_max"] <= 10.0
    assert SharedChannel(QUIET, ["a"], np.random.default_rng(0)).stats["a"].dropped_age == 0


def test_range_sets_the_delay_and_the_loss() -> None:
    ch = SharedChannel(LinkConfig(), ["auv1"], np.random.default_rng(1))
    end = ch.send("auv1", FRAME, 0.0, 300.0)
    ((t, robot, _),) = ch.deliver_until(10.0)
    assert robot == "auv1" and t == pytest.approx(end + 0.2)
    lost = {}
    for range_m in (50.0, 2000.0):
        ch = SharedChannel(LinkConfig(max_age_s=1e6), ["auv1"], np.random.default_rng(2))
        for i in range(2000):
            ch.send("auv1", FRAME, i * 2.0, range_m)
        lost[range_m] = ch.stats["auv1"].lost / 2000
    assert lost[50.0] == pytest.approx(1 - np.exp(-50 / 5000), abs=0.01)
    assert lost[2000.0] == pytest.approx(1 - np.exp(-2000 / 5000), abs=0.04)


def test_faults_apply_per_frame_and_a_seed_gives_the_same_run() -> None:
    cfg = LinkConfig(loss=0.2, dup=0.2, reorder=0.2, bitflip=0.2, max_age_s=30.0)

    def run(seed: int) -> tuple[list, dict]:
        ch = SharedChannel(cfg, ["auv1", "auv2", "auv3"], np.random.default_rng(seed))
        out = []
        for k, t in enumerate(np.arange(0.0, 120.0, 0.4)):
            ch.send(f"auv{k % 3 + 1}", bytes([k % 256]) * 64, float(t), 100.0 + k % 50)
            out += ch.deliver_until(float(t))
        return out + ch.deliver_until(1e9), ch.as_dict()

    a, sa = run(5)
    assert a == run(5)[0] and a != run(6)[0]
    total = {k: sum(s[k] for s in sa.values()) for k in ("sent", "lost", "duplicated", "reordered", "corrupted", "delivered")}
    assert total["delivered"] == len(a) == total["sent"] - total["lost"] + total["duplicated"]
    assert min(total[k] for k in ("lost", "duplicated", "reordered", "corrupted")) > 0
    assert [t for t, _, _ in a] == sorted(t for t, _, _ in a)


def test_bad_use_is_a_clear_error() -> None:
    ch = SharedChannel(QUIET, ["auv1"], np.random.default_rng(0))
    with pytest.raises(ConfigError):
        ch.send("auv1", bytes(1000), 0.0)  # 1.6 s > 1.5 s of a slot
    with pytest.raises(ConfigError):
        ch.send("auv9", FRAME, 0.0)
    with pytest.raises(ConfigError):
        SharedChannel(QUIET.model_copy(update={"guard_s": 2.0}), ["auv1"], np.random.default_rng(0))
