"""Robot clocks: the ClockModel's conversions, and simulated recordings stamped on each robot's own clock."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from protocol.errors import ConfigError
from tools.clocks import CLOCK_OFFSETS_METADATA, ClockModel, RobotClock
from tools.sim.cli import sim
from tools.sim.config import SimConfig


def test_clock_model_round_trips_and_recovers_t0_from_first_log_times() -> None:
    t0 = 1_700_000_000.0
    model = ClockModel(t0, {"usv": RobotClock(-90.0, 40.0), "auv1": RobotClock(75.5, -30.0)})
    for robot in ("usv", "auv1", "auv2"):
        for t in (t0, t0 + 10.0, t0 + 3600.0):
            assert model.to_reference(robot, model.to_robot(robot, t)) == pytest.approx(t, abs=1e-6)
    assert model.to_robot("usv", t0 + 1000.0) == pytest.approx(t0 + 1000.0 - 90.0 + 0.04)
    assert model.to_robot("auv2", t0 + 5.0) == t0 + 5.0  # not listed: the reference clock
    assert model.robot_to_robot("auv1", "usv", model.to_robot("auv1", t0 + 50.0)) == pytest.approx(
        model.to_robot("usv", t0 + 50.0)
    )
    # a file whose robots all start logging at reference t0 + 0 .. 2 s
    first = {"usv": model.to_robot("usv", t0 + 2.0), "auv1": model.to_robot("auv1", t0)}
    again = ClockModel.from_metadata(model.metadata(), first)
    assert again.t0_ref_s == pytest.approx(t0, abs=1e-6) and again.clocks == model.clocks
    with pytest.raises(ConfigError):
        ClockModel.from_metadata({"usv": "ten seconds"}, first)


def _first_log_s(path: Path) -> tuple[dict[str, dict[str, str]], dict[str, float]]:
    with path.open("rb") as f:
        r = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        first: dict[str, float] = {}
        for _, ch, msg in r.iter_messages(log_time_order=False):
            robot = ch.topic.split("/")[1]
            first[robot] = min(first.get(robot, float("inf")), msg.log_time * 1e-9)
    return meta, first


def test_field_missions_stamp_each_robot_on_its_own_clock(tmp_path: Path) -> None:
    cfg = SimConfig()
    field = sim("waterfront", 3, 1.0, 1, tmp_path / "f.mcap", cfg=cfg)[0]
    meta, first = _first_log_s(field)
    offsets = meta[CLOCK_OFFSETS_METADATA]
    assert set(offsets) == {"usv", "auv1"}
    model = ClockModel.from_metadata(offsets, first)
    assert model.t0_ref_s == pytest.approx(cfg.start_time_unix, abs=1e-6)
    for robot, t in first.items():  # ground truth at mission t = 0 is each robot's first message
        assert t - cfg.start_time_unix == pytest.approx(model.clocks[robot].offset_s, abs=1e-6)
    assert abs(model.clocks["usv"].offset_s - model.clocks["auv1"].offset_s) > 1.0
    split = sim("waterfront", 3, 1.0, 1, tmp_path / "s.mcap", split=True, cfg=cfg)
    for paths in ([field], split):
        from_files = ClockModel.from_recordings(paths)
        # from the sensors' first units alone (ground truth is left out): they arrive a few ms after t0, which moves
        # a 50 ppm clock by well under a microsecond
        assert from_files.clocks == model.clocks and from_files.t0_ref_s == pytest.approx(cfg.start_time_unix, abs=0.05)
    ideal = sim("waterfront", 3, 1.0, 1, tmp_path / "i.mcap", cfg=cfg.model_copy(update={"realism": "ideal"}))[0]
    meta, first = _first_log_s(ideal)
    assert CLOCK_OFFSETS_METADATA not in meta and set(first.values()) == {cfg.start_time_unix}
    assert ClockModel.from_recordings([ideal]).to_robot("usv", cfg.start_time_unix + 5.0) == cfg.start_time_unix + 5.0


def test_a_truncated_recording_keeps_its_clocks(tmp_path: Path) -> None:
    """A recorder killed mid-mission leaves no summary; its clocks come from the metadata written before any chunk
    and the first units read from the start, as the complete file's do."""
    from drivers.replay import McapFile, ReplaySource
    from tools.mission_replay import clock_model

    full = sim("waterfront", 3, 2.0, 1, tmp_path / "f.mcap", cfg=SimConfig())[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 2 // 3])
    assert not McapFile(cut).complete
    whole, truncated = ClockModel.from_recordings([full]), clock_model(ReplaySource([cut]).files)
    assert truncated is not None and truncated.clocks == whole.clocks
    assert truncated.t0_ref_s == pytest.approx(whole.t0_ref_s, abs=0.05)
    assert McapFile(cut).first_log_times().items() <= McapFile(full).first_log_times().items()
