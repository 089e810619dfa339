import math

import numpy as np
import pytest

from onboard_usv.registration import RegistrationResult
from onboard_usv.registration_config import RegistrationConfig
from onboard_usv.scheduler import Candidate, RegistrationBudget, RegistrationScheduler
from protocol.errors import WaterlineError

# 100 ms/s, at most 1 s of unspent budget; a registration of n nodes costs 10 ms + n * 0.01 ms
CFG = RegistrationConfig(
    budget_ms_per_s=100.0,
    budget_burst_s=1.0,
    cost_base_ms=10.0,
    cost_ms_per_node=0.01,
    cost_estimate_ms=20.0,
    queue_size=8,
    candidate_max_age_s=30.0,
)


def cand(auv: int, usv: int, dist: float = 0.5, robot: str = "auv0", auv_v: int = 0, usv_v: int = 0) -> Candidate:
    return Candidate(robot, auv, usv, auv_v, usv_v, dist)


def result(nodes: int, wall_ms: float = 0.0) -> RegistrationResult:
    return RegistrationResult(
        (0.0, 0.0, 0.0),
        np.eye(3),
        1.0,
        0.1,
        100,
        0.5,
        True,
        rotation_window=True,
        nodes=nodes,
        timings={"global_ms": wall_ms, "refine_ms": 0.0},
    )


def test_nothing_is_released_before_budget_accrues_and_then_at_most_the_budget():
    s = RegistrationScheduler(CFG)
    for i in range(6):
        s.offer(cand(i, 0), 0.0)
    assert s.due(0.0) == []  # no mission time has passed: no budget
    out = s.due(0.5)  # 50 ms of budget, 20 ms reserved per registration: 3 released (the third goes into debt)
    assert len(out) == 3
    for c in out:
        s.charge(c, result(1000))  # 20 ms each: 60 ms charged against 50 ms
    assert s.credit_ms == pytest.approx(-10.0)
    assert s.due(0.55) == []  # 5 ms accrued, still in debt
    assert len(s.due(0.7)) == 1
    assert s.stats.released == 4 and len(s) == 2


def test_long_run_spending_follows_the_budget():
    s = RegistrationScheduler(CFG)
    spent, t = 0.0, 0.0
    rng = np.random.default_rng(1)
    for step in range(600):  # 60 s, 10 offers per second, costs 15-55 ms
        t = 0.1 * step
        s.offer(cand(step, step % 7, float(rng.random())), t)
        for c in s.due(t):
            spent += s.charge(c, result(int(rng.integers(500, 4500))))
    assert spent == pytest.approx(s.stats.charged_ms)
    # what was spent never runs ahead of the budget by more than the burst plus one registration
    assert spent <= CFG.budget_ms_per_s * t + CFG.budget_ms_per_s * CFG.budget_burst_s + 55.0
    assert spent >= CFG.budget_ms_per_s * t - CFG.budget_ms_per_s * CFG.budget_burst_s - 55.0
    assert s.stats.candidates_deferred > 0 and s.stats.candidates_dropped > 0


def test_unspent_budget_is_capped_at_the_burst():
    s = RegistrationScheduler(CFG)
    s.due(0.0)
    for i in range(20):
        s.offer(cand(i, 0), 99.0)
    out = s.due(100.0)  # 100 s idle, but at most 1 s = 100 ms accrues: 5 reservations of 20 ms
    assert len(out) == 5
    assert s.credit_ms == pytest.approx(0.0)


def test_priority_order_when_released_one_at_a_time():
    s = RegistrationScheduler(CFG.model_copy(update={"cost_estimate_ms": 100.0}))
    s.due(0.0)
    s.offer(cand(1, 1, 0.1), 0.0)
    (first,) = s.due(0.01)  # 1 ms of credit, a 100 ms reservation: one at a time
    s.charge(first, result(9_000))  # 100 ms
    s.offer(cand(1, 2, 0.2), 1.0)
    s.offer(cand(2, 3, 0.9), 1.0)
    s.offer(cand(2, 4, 0.3), 1.0)
    s.offer(cand(1, 1, 0.05, auv_v=1), 1.0)
    order = []
    t = 1.0
    while len(s):
        t += 1.0  # 100 ms accrues each second: one registration
        for c in s.due(t):
            order.append((c.auv_index, c.usv_index, c.auv_version))
            s.charge(c, result(9_000))
    # untried pairs first: AUV submap 2 (no registration yet) before submap 1, nearest first; once both submaps
    # have one, by distance; the retry of (1, 1) at a new AUV submap version last despite its small distance
    assert order == [(2, 4, 0), (1, 2, 0), (2, 3, 0), (1, 1, 1)]


def test_a_pair_is_never_released_twice_at_the_same_versions():
    s = RegistrationScheduler(CFG.model_copy(update={"budget_ms_per_s": 1000.0}))
    s.due(0.0)
    seen = []
    for step in range(50):
        t = 0.1 * step
        for a in range(3):
            s.offer(cand(a, step % 4), t)  # the same 12 pairs over and over
        for c in s.due(t):
            seen.append(c.key)
            s.charge(c, result(100))
    assert len(seen) == len(set(seen)) == 12
    assert s.stats.repeats > 0
    # a changed USV submap makes the pair new again
    assert s.offer(cand(0, 0, usv_v=1), 6.0)
    assert [c.key for c in s.due(6.0)] == [cand(0, 0, usv_v=1).key]


def test_the_same_pair_waiting_is_not_duplicated_and_newer_versions_supersede():
    s = RegistrationScheduler(CFG)
    assert s.offer(cand(1, 1, 0.5), 0.0)
    assert s.offer(cand(1, 1, 0.2), 0.0)
    assert len(s) == 1
    assert s.offer(cand(1, 1, 0.9, auv_v=2), 0.0)
    assert len(s) == 1 and s.stats.superseded == 1
    s.due(0.0)
    (c,) = s.due(1.0)
    assert c.auv_version == 2


def test_full_queue_drops_the_worst_and_counts_it():
    s = RegistrationScheduler(CFG)
    for i in range(CFG.queue_size):
        assert s.offer(cand(i, 0, dist=0.1 * (i + 1)), 0.0)
    assert not s.offer(cand(100, 0, dist=5.0), 0.0)  # worse than everything queued: dropped itself
    assert s.offer(cand(101, 0, dist=0.05), 0.0)  # better: the worst queued goes
    assert len(s) == CFG.queue_size
    assert s.stats.dropped_full == 2 and s.stats.candidates_dropped == 2
    s.due(0.0)
    released = []
    t = 0.0
    while len(s):
        t += 1.0
        released += s.due(t)
    assert cand(CFG.queue_size - 1, 0).pair not in {c.pair for c in released}
    assert released[0].auv_index == 101


def test_old_candidates_are_dropped_and_waiting_ones_counted_deferred_once():
    s = RegistrationScheduler(CFG.model_copy(update={"budget_ms_per_s": 10.0}))
    s.due(0.0)
    for i in range(5):
        s.offer(cand(i, 0), 0.0)
    for t in range(1, 6):
        for c in s.due(float(t)):
            s.charge(c, result(1000))  # 20 ms each, 10 ms/s: one every 2 s (t = 1, 3, 5)
    assert s.stats.released == 3
    assert s.stats.candidates_deferred == 4  # all but the first waited; each counted once, however long
    assert s.due(40.0) == []  # the two still waiting are older than candidate_max_age_s
    assert s.stats.dropped_old == 2 and s.stats.candidates_dropped == 2
    assert len(s) == 0


def test_replay_is_deterministic_and_wall_mode_charges_measured_time():
    def run(cfg: RegistrationConfig) -> tuple[list[tuple[str, int, int, int, int]], float]:
        s = RegistrationScheduler(cfg)
        rng = np.random.default_rng(3)
        out = []
        for step in range(300):
            t = 0.1 * step
            for _ in range(int(rng.integers(0, 4))):
                s.offer(cand(int(rng.integers(0, 40)), int(rng.integers(0, 40)), float(rng.random()), robot=f"auv{step % 2}"), t)
            for c in s.due(t):
                out.append(c.key)
                # the measured time differs run to run; the node count does not
                s.charge(c, result(int(rng.integers(100, 5000)), wall_ms=float(np.random.default_rng().uniform(1, 90))))
        return out, s.stats.charged_ms

    a, spent_a = run(CFG)
    b, spent_b = run(CFG)
    assert a == b and spent_a == spent_b and len(a) > 20
    wall = RegistrationScheduler(CFG.model_copy(update={"cost_mode": "wall"}))
    assert wall.cost_ms(result(5000, wall_ms=7.5)) == 7.5
    assert RegistrationScheduler(CFG).cost_ms(result(5000, wall_ms=7.5)) == pytest.approx(10.0 + 50.0)


def test_misuse_is_refused():
    s = RegistrationScheduler(CFG)
    s.due(5.0)
    with pytest.raises(WaterlineError, match="went back"):
        s.due(4.0)
    with pytest.raises(WaterlineError, match="not released"):
        s.charge(cand(1, 1), result(10))
    s.offer(cand(1, 1), 5.0)
    (c,) = s.due(6.0)
    s.charge(c, result(10))
    with pytest.raises(WaterlineError, match="already charged"):
        s.charge(c, result(10))
    assert math.isfinite(s.credit_ms)


def test_schedulers_sharing_a_budget_spend_it_once() -> None:
    budget = RegistrationBudget(CFG)
    first, second = RegistrationScheduler(CFG, budget), RegistrationScheduler(CFG, budget)
    alone = RegistrationScheduler(CFG)
    spent = np.zeros((2, 2))  # [scheduler, half of the run]
    t = 0.0
    for step in range(400):  # 40 s; the first has candidates for the first 20 s only
        t = 0.1 * step
        for s in (first, second, alone):
            if s is not first or step < 200:
                s.offer(cand(step, 0), t)
                s.offer(cand(step, 1), t)
        for k, s in enumerate((first, second)):
            for c in s.due(t + 0.01 * k):  # the second asks just after the first
                spent[k, int(step >= 200)] += s.charge(c, result(2000))  # 30 ms each
        for c in alone.due(t):
            alone.charge(c, result(2000))
    # together they spend what one scheduler alone spends: the budget, within its burst and one registration
    assert spent.sum() == pytest.approx(budget.charged_ms)
    assert abs(spent.sum() - alone.stats.charged_ms) <= 30.0 + CFG.budget_ms_per_s * CFG.budget_burst_s
    assert spent.sum() <= CFG.budget_ms_per_s * (t + 0.01) + CFG.budget_ms_per_s * CFG.budget_burst_s + 30.0
    # while both have candidates each is served when the budget has credit at its turn; once the first's are gone
    # the second has the whole budget
    assert spent[0, 0] > 0.0 and spent[1, 0] > 0.0
    assert spent[1, 1] >= CFG.budget_ms_per_s * 20.0 - 8 * 30.0 - 30.0  # all but the first's last queue (8)
