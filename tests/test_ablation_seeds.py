"""``waterline ablation``'s train / test seed split."""

from __future__ import annotations

import multiprocessing
from pathlib import Path

import pytest

from protocol.errors import ConfigError
from tools.ablation import parse_seeds, run_ablation
from tools.config import WaterlineConfig


def test_seed_ranges_parse_and_bad_ones_are_clear_errors() -> None:
    assert parse_seeds("0-3") == [0, 1, 2, 3] and parse_seeds("7") == [7] and parse_seeds(" 2 - 2 ") == [2]
    for bad in ("3-1", "a-b", "-1", "1-", ""):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_train_and_test_seeds_must_be_disjoint(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="disjoint"):
        run_ablation(tmp_path, ["harbor"], [0, 1], [1, 2], 10.0, 1, WaterlineConfig(), log=lambda _: None)
    assert not (tmp_path / "missions").exists()  # refused before simulating anything


def _mission_digest(env: str, seed: int) -> tuple[str, int, float]:
    """A small deterministic job: the summed ground-truth x of a short simulated mission."""
    from tools.sim.config import SimConfig
    from tools.sim.mission import simulate

    events = [e for e in simulate(env, seed, 0.5, 1, SimConfig(realism="ideal")) if e.sensor == "ground_truth"]
    return env, seed, float(sum(e.data.xyz[0] for e in events))  # type: ignore[union-attr]


def _square_in_a_child(n: int) -> int:
    """A job that starts a process of its own, as a replay does (its AUV halves and LiDAR front end)."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return int(pool.apply(_square, (n,)))


def _square(n: int) -> int:
    return n * n


@pytest.mark.slow
def test_fan_out_on_a_two_worker_local_cluster_gives_the_serial_results() -> None:
    from tools.fanout import fan_out

    jobs = [(env, seed) for env in ("bridge", "harbor") for seed in (0, 1)]
    serial = fan_out(_mission_digest, jobs, 1, None)
    assert [j[:2] for j in serial] == jobs and len({j[2] for j in serial}) == 4
    assert fan_out(_mission_digest, jobs, 2, None) == serial
    assert fan_out(_square_in_a_child, [(2,), (3,)], 2, None) == [4, 9]  # the workers may have children
    with pytest.raises(ConfigError):
        fan_out(_mission_digest, jobs, 0, None)


def test_a_grid_that_stopped_resumes_with_the_cases_it_finished(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    import tools.ablation as ablation

    mission = tmp_path / "missions" / "harbor_seed3_60s_1auv.mcap"
    mission.parent.mkdir()
    mission.write_bytes(b"a mission")  # present: not simulated
    replayed: list[Path] = []

    def replay(missions: list[Path], run_dir: Path, cfg: WaterlineConfig) -> None:
        replayed.append(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)

    def evaluate(run_dir: Path, missions: list[Path]) -> dict[str, object]:
        res = {"case": run_dir.name}
        (run_dir / "eval.json").write_text(json.dumps(res))
        return res

    monkeypatch.setattr(ablation, "run_replay", replay)
    monkeypatch.setattr(ablation, "evaluate_run", evaluate)
    first = ablation._run_mission(tmp_path, "harbor", 3, 60.0, 1, WaterlineConfig(), lambda _: None)
    assert len(replayed) == 4 and all((d / ablation.CASE_FILE).is_file() for d in replayed)
    (replayed[2] / ablation.CASE_FILE).unlink()  # case 3 stopped before its evaluation was complete
    replayed.clear()
    again = ablation._run_mission(tmp_path, "harbor", 3, 60.0, 1, WaterlineConfig(), lambda _: None)
    assert [d.name for d in replayed] == ["case3"] and again == first
    replayed.clear()
    other = WaterlineConfig().model_copy(deep=True)
    other.usv.registration.overlap_min = 0.8  # another configuration: nothing is reused
    ablation._run_mission(tmp_path, "harbor", 3, 60.0, 1, other, lambda _: None)
    assert len(replayed) == 4
