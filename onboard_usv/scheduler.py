"""Registration scheduling: candidate pairs wait in a priority queue and are released within a cost budget.

Candidates (AUV keyframe, USV keyframe) arrive faster than the USV can register them on large scenes. The
scheduler releases at most `budget_ms_per_s` of registration cost per second of mission time (a token bucket
that holds at most `budget_burst_s` of unspent budget), best candidates first:

1. pairs never registered before ahead of pairs retried because one of their submaps changed,
2. then AUV submaps (at their version) with fewer registrations released so far (novel places first),
3. then the smaller descriptor distance, then the earlier offer.

A pair at the same submap versions is released at most once. What the budget cannot cover waits (deferred,
counted once per candidate) until it is released or dropped: the queue holds at most `queue_size` candidates
(the worst one goes) and a candidate waits at most `candidate_max_age_s`. With `cost_mode="model"` the cost
charged for a registration is a function of its search nodes, so the same input releases the same candidates
run to run; `cost_mode="wall"` charges the measured milliseconds (live). Every loop closer of one USV draws on
one `RegistrationBudget`, so the USV's registrations together stay within the budget however many closers it runs;
the closers ask in a fixed order (the pipeline's), the first to ask is served first.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

from onboard_usv.registration import RegistrationResult
from onboard_usv.registration_config import RegistrationConfig
from protocol.errors import WaterlineError


@dataclass(frozen=True)
class Candidate:
    """A pair to register: AUV keyframe `auv_index` of trajectory segment `robot` against USV keyframe `usv_index`.

    The versions name the submaps' contents (bumped when a submap is rebuilt differently); `descriptor_distance`
    is the range-histogram distance that proposed the pair (smaller first).
    """

    robot: str
    auv_index: int
    usv_index: int
    auv_version: int
    usv_version: int
    descriptor_distance: float

    @property
    def pair(self) -> tuple[str, int, int]:
        return (self.robot, self.auv_index, self.usv_index)

    @property
    def key(self) -> tuple[str, int, int, int, int]:
        """What is registered at most once: the pair at its submap versions."""
        return (self.robot, self.auv_index, self.usv_index, self.auv_version, self.usv_version)


@dataclass
class SchedulerStats:
    """Counts since the start. `candidates_dropped` = dropped because the queue was full + because too old."""

    offered: int = 0
    released: int = 0
    repeats: int = 0  # offers of a pair already released at the same versions (ignored)
    superseded: int = 0  # queued candidates replaced by the same pair at newer submap versions
    candidates_deferred: int = 0
    dropped_full: int = 0
    dropped_old: int = 0
    charged_ms: float = 0.0

    @property
    def candidates_dropped(self) -> int:
        return self.dropped_full + self.dropped_old


@dataclass
class _Waiting:
    candidate: Candidate
    offered_s: float
    seq: int
    deferred: bool = False


class RegistrationBudget:
    """The token bucket: `budget_ms_per_s` of registration cost accrues per second of mission time, at most
    `budget_burst_s` of it unspent; a registration released `reserve`s an estimate of its cost and `settle`s it with
    the real one. Shared by the schedulers of one USV, whose mission times interleave: time is the latest seen."""

    def __init__(self, config: RegistrationConfig) -> None:
        self.config = config
        self.credit_ms = 0.0  # available now (negative: registrations released cost more than had accrued)
        self.charged_ms = 0.0
        self.charges = 0
        self._clock_s: float | None = None

    def accrue(self, mission_time_s: float) -> None:
        """Add the budget of the mission time since the latest time seen (an earlier time adds nothing)."""
        cfg = self.config
        if self._clock_s is None or mission_time_s > self._clock_s:
            elapsed = 0.0 if self._clock_s is None else mission_time_s - self._clock_s
            self._clock_s = mission_time_s
            self.credit_ms = min(self.credit_ms + cfg.budget_ms_per_s * elapsed, cfg.budget_ms_per_s * cfg.budget_burst_s)

    def reserve(self) -> float:
        """Take the cost estimate of one registration: `cost_estimate_ms` before any charge, then the mean charge."""
        estimate = self.charged_ms / self.charges if self.charges else self.config.cost_estimate_ms
        self.credit_ms -= estimate
        return estimate

    def settle(self, reserved_ms: float, cost_ms: float) -> None:
        """Replace a reservation by the registration's real cost."""
        self.credit_ms += reserved_ms - cost_ms
        self.charged_ms += cost_ms
        self.charges += 1


class RegistrationScheduler:
    """`offer` candidates, take what is `due` at a mission time, register them, `charge` each result; the budget
    is its own unless one shared with other schedulers is given."""

    def __init__(self, config: RegistrationConfig, budget: RegistrationBudget | None = None) -> None:
        self.config = config
        self.budget = RegistrationBudget(config) if budget is None else budget
        self.stats = SchedulerStats()
        self._queue: dict[tuple[str, int, int], _Waiting] = {}
        self._done: set[tuple[str, int, int, int, int]] = set()
        self._done_pairs: set[tuple[str, int, int]] = set()
        self._released_per_submap: dict[tuple[str, int, int], int] = {}
        self._reserved: dict[tuple[str, int, int, int, int], float] = {}
        self._clock_s: float | None = None
        self._seq = 0

    def __len__(self) -> int:
        return len(self._queue)

    @property
    def credit_ms(self) -> float:
        """Budget available now (negative: registrations released cost more than the budget had)."""
        return self.budget.credit_ms

    def _order(self, w: _Waiting) -> tuple[int, int, float, int]:
        c = w.candidate
        retry = int(c.pair in self._done_pairs)
        tries = self._released_per_submap.get((c.robot, c.auv_index, c.auv_version), 0)
        return (retry, tries, c.descriptor_distance, w.seq)

    def offer(self, candidate: Candidate, mission_time_s: float) -> bool:
        """Queue a candidate; False when it is not queued (already registered at these versions, or the worst
        of a full queue). The same pair already waiting at the same versions keeps its place (and the smaller
        distance); waiting at other versions, it is replaced (superseded)."""
        self.stats.offered += 1
        if candidate.key in self._done:
            self.stats.repeats += 1
            return False
        waiting = self._queue.get(candidate.pair)
        if waiting is not None:
            old = waiting.candidate
            if (candidate.auv_version, candidate.usv_version) == (old.auv_version, old.usv_version):
                if candidate.descriptor_distance < old.descriptor_distance:
                    waiting.candidate = candidate
                return True
            self.stats.superseded += 1
            del self._queue[candidate.pair]
        entry = _Waiting(candidate, mission_time_s, self._seq)
        self._seq += 1
        if len(self._queue) >= self.config.queue_size:
            worst = max(self._queue.values(), key=self._order)
            self.stats.dropped_full += 1
            if self._order(entry) > self._order(worst):
                return False
            del self._queue[worst.candidate.pair]
        self._queue[candidate.pair] = entry
        return True

    def due(self, mission_time_s: float) -> list[Candidate]:
        """The candidates to register now, best first, as far as the budget accrued up to `mission_time_s` goes.

        Each one released reserves an estimate of its cost until `charge` gives the real one: `cost_estimate_ms`
        before any charge, then the mean cost charged so far (against the budget, by every scheduler sharing it).
        """
        cfg = self.config
        if self._clock_s is not None and mission_time_s < self._clock_s:
            raise WaterlineError(f"registration scheduler: mission time went back from {self._clock_s} s to {mission_time_s} s")
        self._clock_s = mission_time_s
        self.budget.accrue(mission_time_s)
        for pair in [p for p, w in self._queue.items() if mission_time_s - w.offered_s > cfg.candidate_max_age_s]:
            del self._queue[pair]
            self.stats.dropped_old += 1
        released: list[Candidate] = []
        # a heap of the waiting candidates' orders; an order only worsens (a release adds a try to its AUV
        # submap), so a popped entry whose order changed goes back in with the new one
        heap = [(self._order(w), pair) for pair, w in self._queue.items()]
        heapq.heapify(heap)
        while heap and self.budget.credit_ms > 0.0:
            order, pair = heapq.heappop(heap)
            now = self._order(self._queue[pair])
            if now != order:
                heapq.heappush(heap, (now, pair))
                continue
            c = self._queue.pop(pair).candidate
            self._reserved[c.key] = self.budget.reserve()
            self._done.add(c.key)
            self._done_pairs.add(c.pair)
            submap = (c.robot, c.auv_index, c.auv_version)
            self._released_per_submap[submap] = self._released_per_submap.get(submap, 0) + 1
            self.stats.released += 1
            released.append(c)
        for w in self._queue.values():
            if not w.deferred:
                w.deferred = True
                self.stats.candidates_deferred += 1
        return released

    def cost_ms(self, result: RegistrationResult) -> float:
        """What a registration costs the budget: the node model (`cost_mode="model"`) or its measured time."""
        cfg = self.config
        if cfg.cost_mode == "wall":
            return float(sum(result.timings.values()))
        return cfg.cost_base_ms + cfg.cost_ms_per_node * result.nodes

    def charge(self, candidate: Candidate, result: RegistrationResult) -> float:
        """Settle a released candidate's reservation with the cost of its registration; returns that cost."""
        reserved = self._reserved.pop(candidate.key, None)
        if reserved is None:
            raise WaterlineError(f"registration scheduler: {candidate.key} was not released or is already charged")
        cost = self.cost_ms(result)
        self.budget.settle(reserved, cost)
        self.stats.charged_ms += cost
        return cost
