"""Which AUVs an acceptance rule would merge, and on what, from evaluated replays that never merged.

A replay whose ``pcm.min_independent_submaps`` is too large for any clique (and whose registration gates are loose)
keeps every global registration in ``closures.json``, and ``waterline eval`` labels each one. This replays the
acceptance decision offline as the closures arrived: the gates -> PCM's pairwise consistency over the two robots'
chains (the USV's trajectory and the AUV's dead reckoning, every keyframe step with the config's graph sigmas) -> the
maximum clique of what has arrived -> ``loop_closer.joining`` (independent submaps, rival clique). It prints per AUV
whether the rule merges it, after how many gated closures, and whether a merge was ever on a clique that was mostly
wrong (a false merge). Sweeping a grid of gates and rival ratios over train runs takes seconds, not replays.

``python -m benchmarks.acceptance_sweep RUN_DIR ... [--overlap 0.8 0.9] [--ambiguity none 0.92] [--ratio none 2]``
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np

from benchmarks.field_table import machine
from onboard_usv.closure import Closure
from onboard_usv.config import UsvConfig
from onboard_usv.loop_closer import joining
from onboard_usv.max_clique import maximum_clique
from onboard_usv.outputs import read_tum
from onboard_usv.pcm import OdometryChain, pcm_select
from protocol.errors import WaterlineError
from protocol.trajectory import Trajectory
from tools.evaluate import load_trajectories


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one rule does with one AUV's closures."""

    gated: int  # closures through the gates
    correct: int  # ... of them correct
    first_merge: int | None  # gated closures that had arrived when it first merged
    false_merge: bool  # it was merged at some point on a clique mostly wrong
    merged_at_end: bool
    kept_at_end: int
    kept_correct_at_end: int

    def verdict(self) -> str:
        if self.false_merge:
            return f"FALSE@{self.first_merge}"
        if self.merged_at_end:
            return f"ok@{self.first_merge} {self.kept_correct_at_end}/{self.kept_at_end}"
        return "-" if self.first_merge is None else f"left@{self.first_merge}"


def _chain(traj: Trajectory, sigmas: Sequence[float]) -> OdometryChain:
    poses = [gtsam.Pose2(float(x), float(y), float(t)) for (x, y, _), t in zip(traj.xyz, traj.yaw, strict=True)]
    return OdometryChain.from_poses(list(range(len(poses))), poses, [np.diag(np.square(sigmas))] * (len(poses) - 1))


def keyframe_row(traj: Trajectory, stamp: float) -> int:
    """The row of ``traj`` whose stamp is ``stamp`` (a closure's keyframe in the run's own trajectory)."""
    k = int(np.argmin(np.abs(traj.stamp - stamp)))
    if abs(traj.stamp[k] - stamp) > 1e-3:
        raise WaterlineError(f"no keyframe at t={stamp:.3f} in the trajectory (is it the run's own output?)")
    return k


def outcomes(
    run: Path, cfg: UsvConfig, overlap_min: float, ambiguity_max: float | None, rival_ratio: float | None, every: int = 5
) -> dict[str, Outcome]:
    """The rule's outcome per AUV of one evaluated never-merge run (the decision re-taken every ``every`` closures)."""
    closures = json.loads((run / "closures.json").read_text())
    correct = json.loads((run / "eval.json").read_text())["loop_closures"]["correct"]
    usv = json.loads((run / "metrics.json").read_text())["usv"]
    usv_traj = read_tum(run / "trajectories" / f"{usv}.tum")
    pcm_cfg = cfg.pcm.model_copy(update={"rival_ratio": rival_ratio, "min_clique_size": 1})
    acc = np.diag(np.square(cfg.registration.accuracy_sigmas))
    out = {}
    for robot, dr in load_trajectories(run, "baselines", ".dead_reckoning.tum").items():
        rows = [
            (c, bool(ok))
            for c, ok in zip(closures, correct, strict=True)
            if c["robot"] == robot
            and c["gate"]
            and not c["guided"]
            and c["overlap"] >= overlap_min
            and (ambiguity_max is None or c["ambiguity"] <= ambiguity_max)
        ]
        ok = np.array([o for _, o in rows], dtype=bool)
        if not rows:
            out[robot] = Outcome(0, 0, None, False, False, 0, 0)
            continue
        chains = {usv: _chain(usv_traj, cfg.graph.odometry_sigmas), robot: _chain(dr, cfg.graph.min_odometry_sigmas)}
        made = [
            Closure(
                usv, keyframe_row(usv_traj, c["usv_stamp"]), robot, keyframe_row(dr, c["auv_stamp"]), gtsam.Pose2(*c["pose"]), acc
            )
            for c, _ in rows
        ]
        consistency = pcm_select(made, chains, pcm_cfg).consistency
        sources = [c["auv_index"] for c, _ in rows]
        first, false_merge, kept = None, False, []
        for n in [*range(every, len(rows), every), len(rows)]:
            sub = consistency[:n, :n]
            clique = maximum_clique(sub)
            clique = clique if len(clique) >= cfg.pcm.min_clique_size else []
            kept = joining(clique, sub, sources[:n], pcm_cfg, cfg.submaps.sonar_window)
            if kept:
                first = n if first is None else first
                false_merge = false_merge or float(ok[kept].mean()) < 0.5
        out[robot] = Outcome(len(rows), int(ok.sum()), first, false_merge, bool(kept), len(kept), int(ok[kept].sum()))
    return out


def _value(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="evaluated never-merge replay folders")
    ap.add_argument("--overlap", nargs="+", type=float, default=[0.8, 0.85, 0.9])
    ap.add_argument("--ambiguity", nargs="+", type=_value, default=[None, 0.92])
    ap.add_argument("--ratio", nargs="+", type=_value, default=[None, 2.0])
    args = ap.parse_args(argv)
    cfg = UsvConfig()
    header = True
    for o in args.overlap:
        for a in args.ambiguity:
            for r in args.ratio:
                results = {f"{run.name}:{robot}": v for run in args.runs for robot, v in outcomes(run, cfg, o, a, r).items()}
                if header:
                    print("| overlap_min | ambiguity_max | rival_ratio | " + " | ".join(results) + " |")
                    print("| --- | --- | --- |" + " --- |" * len(results))
                    header = False
                print(f"| {o} | {a} | {r} | " + " | ".join(v.verdict() for v in results.values()) + " |")
    print(f"\nprinted on: {machine()}")


if __name__ == "__main__":
    main()
