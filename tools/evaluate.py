"""Accuracy against ground truth: MAE/RMSE after SE(2) alignment, final error, loop-closure precision/recall.

``evaluate_run`` writes ``eval.json``, ``truth/<robot>.tum`` (ground truth for evo) and per AUV the plots
``eval_<auv>.png`` (trajectories) and ``eval_<auv>_error.png`` (position error over mission time).

Alignments: (a) ``usv_aligned`` — one SE(2) transform fitting the USV estimate to its truth, applied to every
robot (the merged frame is the USV's); (b) ``self_aligned`` — each trajectory fitted to its own truth;
(c) ``final_error`` — distance between the last estimated and true positions under (a) (under (b) for
trajectories that live in their own frame: dead reckoning and single-robot baselines).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.replay import GroundTruthPose, ReplaySource
from onboard_usv.outputs import read_tum
from onboard_usv.segments import base_robot
from protocol.errors import WaterlineError
from protocol.geometry import FloatArray, se2_between, transform_points_2d, wrap_angle
from protocol.trajectory import Trajectory

CLOSURE_TOLERANCE_M = 1.0
CLOSURE_TOLERANCE_RAD = math.radians(5.0)


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Position errors of one trajectory against truth (metres)."""

    mae: float
    rmse: float
    final: float
    n: int


def truth_at(gt: Sequence[GroundTruthPose], stamps: FloatArray) -> FloatArray:
    """(N, 3) x, y, yaw of ground truth linearly interpolated at ``stamps`` (seconds)."""
    if not gt:
        raise WaterlineError("no ground truth to evaluate against")
    t = np.array([g.t_ns * 1e-9 for g in gt])
    xy = np.array([g.xyz[:2] for g in gt])
    q = np.array([g.quat_xyzw for g in gt])
    yaw = np.unwrap(np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)))
    return np.column_stack(
        [np.interp(stamps, t, xy[:, 0]), np.interp(stamps, t, xy[:, 1]), wrap_angle(np.interp(stamps, t, yaw))]
    )


def fit_se2(src: FloatArray, dst: FloatArray) -> tuple[float, float, float]:
    """Least-squares SE(2) (x, y, theta) with dst ≈ R src + t (Kabsch/Umeyama without scale)."""
    if len(src) == 0:
        return 0.0, 0.0, 0.0
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    c, s = math.cos(theta), math.sin(theta)
    t = md - np.array([[c, -s], [s, c]]) @ ms
    return float(t[0]), float(t[1]), theta


def position_errors(est_xy: FloatArray, true_xy: FloatArray) -> FloatArray:
    """(N,) horizontal distance (m) between each estimated and true position."""
    return np.asarray(np.linalg.norm(est_xy - true_xy, axis=1), dtype=np.float64)


def error_stats(est_xy: FloatArray, true_xy: FloatArray) -> ErrorStats:
    d = position_errors(est_xy, true_xy)
    if d.size == 0:
        return ErrorStats(math.nan, math.nan, math.nan, 0)
    return ErrorStats(float(d.mean()), float(np.sqrt(np.mean(d**2))), float(d[-1]), int(d.size))


def evaluate_trajectories(
    estimates: Mapping[str, Trajectory],
    truth: Mapping[str, Sequence[GroundTruthPose]],
    usv: str,
    own_frame: Sequence[str] = (),
) -> dict[str, dict[str, Any]]:
    """Per-robot errors under the alignments above. ``own_frame``: robots not in the USV's frame."""
    usv_align = (0.0, 0.0, 0.0)
    if estimates.get(usv):
        usv_align = fit_se2(estimates[usv].xy, truth_at(truth[usv], estimates[usv].stamp)[:, :2])
    out: dict[str, dict[str, Any]] = {}
    for robot, poses in estimates.items():
        if not poses or robot not in truth:
            continue
        true_xy = truth_at(truth[robot], poses.stamp)[:, :2]
        est = poses.xy
        self_align = fit_se2(est, true_xy)
        res = {
            "self_aligned": asdict(error_stats(transform_points_2d(self_align, est), true_xy)),
            "in_usv_frame": robot not in own_frame,
        }
        if robot not in own_frame:
            res["usv_aligned"] = asdict(error_stats(transform_points_2d(usv_align, est), true_xy))
        out[robot] = res
    return out


def closure_errors(closures: Sequence[Mapping[str, Any]], truth: Mapping[str, Sequence[GroundTruthPose]], usv: str) -> FloatArray:
    """(N, 3) error of each closure's measured pose (AUV keyframe in the USV keyframe's frame) against the truth:
    x, y (m) in the true source keyframe's frame and theta (rad), i.e. the true pose's inverse composed with it."""
    return pair_closure_errors(
        [
            {"robot_a": usv, "stamp_a": c["usv_stamp"], "robot_b": c["robot"], "stamp_b": c["auv_stamp"], "pose": c["pose"]}
            for c in closures
        ],
        truth,
    )


def pair_closure_errors(closures: Sequence[Mapping[str, Any]], truth: Mapping[str, Sequence[GroundTruthPose]]) -> FloatArray:
    """(N, 3) error of closures between any two robots (``inter_auv_closures.json``: keyframe b of robot_b in the
    frame of keyframe a of robot_a, stamped in each robot's clock) against the truth, as ``closure_errors``."""
    out = np.zeros((len(closures), 3))
    true_poses = {}
    for side in ("a", "b"):
        poses = np.zeros((len(closures), 3))
        for robot in {c[f"robot_{side}"] for c in closures}:
            rows = [k for k, c in enumerate(closures) if c[f"robot_{side}"] == robot]
            poses[rows] = truth_at(truth[robot], np.array([closures[k][f"stamp_{side}"] for k in rows]))
        true_poses[side] = poses
    for k, c in enumerate(closures):
        out[k] = se2_between(se2_between(tuple(true_poses["a"][k]), tuple(true_poses["b"][k])), tuple(c["pose"]))
    return out


def closure_truth(closures: Sequence[Mapping[str, Any]], truth: Mapping[str, Sequence[GroundTruthPose]], usv: str) -> list[bool]:
    """Whether each closure's measured pose (AUV keyframe in the USV keyframe's frame) matches the truth."""
    return closure_verdicts(closure_errors(closures, truth, usv))


def closure_verdicts(errors: FloatArray) -> list[bool]:
    """Whether each closure error ((N, 3): x, y m, theta rad) is within the tolerance of a correct closure."""
    return [bool(math.hypot(e[0], e[1]) <= CLOSURE_TOLERANCE_M and abs(e[2]) <= CLOSURE_TOLERANCE_RAD) for e in errors]


def closure_scores(closures: Sequence[Mapping[str, Any]], correct: Sequence[bool]) -> dict[str, Any]:
    """Precision = correct accepted / accepted; recall = correct accepted / correct among all registrations tried
    (``correct``: each closure's verdict, ``closure_truth``)."""
    accepted = [c.get("accepted", False) for c in closures]
    tp = sum(1 for a, o in zip(accepted, correct, strict=True) if a and o)
    n_acc = sum(accepted)
    n_true = sum(correct)
    return {
        "tried": len(closures),
        "accepted": n_acc,
        "accepted_correct": tp,
        "accepted_false": n_acc - tp,
        "correct_tried": n_true,
        "precision": tp / n_acc if n_acc else None,
        "recall": tp / n_true if n_true else None,
        "tolerance": {"metres": CLOSURE_TOLERANCE_M, "degrees": math.degrees(CLOSURE_TOLERANCE_RAD)},
    }


def write_truth(out_dir: Path, truth: Mapping[str, Sequence[GroundTruthPose]]) -> None:
    """``truth/<robot>.tum``: every ground-truth pose, ``t x y z qx qy qz qw`` (t in s, full precision), for evo."""
    folder = out_dir / "truth"
    folder.mkdir(parents=True, exist_ok=True)
    for robot, poses in truth.items():
        lines = [" ".join(repr(float(v)) for v in (g.t_ns * 1e-9, *g.xyz, *g.quat_xyzw)) for g in poses]
        (folder / f"{robot}.tum").write_text("\n".join(lines) + ("\n" if lines else ""))


METHODS = (
    ("multi_robot", "usv_aligned", "multi-robot", "USV frame"),
    ("multi_robot", "self_aligned", "multi-robot", "own SE(2) fit"),
    ("dead_reckoning", "self_aligned", "dead reckoning", "own SE(2) fit"),
    ("single_robot", "self_aligned", "single-robot", "own SE(2) fit"),
)


def eval_rows(result: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per robot and method of an evaluation: robot, method, alignment, MAE/RMSE/final (m), poses."""
    rows = []
    for robot in sorted(result["multi_robot"]):
        merged = result["multi_robot"][robot].get("in_usv_frame", False)
        for section, alignment, method, label in METHODS:
            stats = result[section].get(robot, {}).get(alignment)
            if stats:
                name = "not merged (own frame)" if section == "multi_robot" and not merged else method
                rows.append({"robot": robot, "method": name, "alignment": label, **stats})
    return rows


def eval_table(result: Mapping[str, Any]) -> Any:
    """The evaluation as a rich ``Table`` (errors in metres), loop-closure scores in its caption."""
    from rich.table import Table

    t = Table(title="error against ground truth")
    for col in ("robot", "method", "alignment", "MAE (m)", "RMSE (m)", "final (m)", "poses"):
        t.add_column(col, justify="right" if "(m)" in col or col == "poses" else "left")
    for r in eval_rows(result):
        t.add_row(r["robot"], r["method"], r["alignment"], _fmt(r["mae"]), _fmt(r["rmse"]), _fmt(r["final"]), str(r["n"]))
    lc = result["loop_closures"]
    t.caption = (
        f"loop closures: {lc['tried']} tried, {lc['accepted']} accepted, {lc['accepted_correct']} correct "
        f"(precision {_fmt(lc['precision'])}, recall {_fmt(lc['recall'])})"
    )
    for name, label in (("inter_auv_closures", "between AUVs"), ("revisit_closures", "revisits")):
        sc = result.get(name)
        if sc and sc["tried"]:
            t.caption += (
                f"; {label}: {sc['tried']} tried, {sc['accepted']} accepted, {sc['accepted_correct']} correct "
                f"(precision {_fmt(sc['precision'])}, recall {_fmt(sc['recall'])})"
            )
    return t


def _fmt(v: Any) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def load_trajectories(out_dir: Path, sub: str, suffix: str) -> dict[str, Trajectory]:
    """Every ``OUT/<sub>/<robot><suffix>`` TUM file of a replay folder by robot (or AUV segment) name; {} without it."""
    folder = out_dir / sub
    return {p.name[: -len(suffix)]: read_tum(p) for p in sorted(folder.glob(f"*{suffix}"))} if folder.is_dir() else {}


def evaluate_run(out_dir: Path, missions: Sequence[Path]) -> dict[str, Any]:
    """Evaluate a replay's output folder against the missions' ground truth; writes ``eval.json`` and plots."""
    if not (out_dir / "trajectories").is_dir():
        raise WaterlineError(f"{out_dir}: no trajectories/ folder (is it a replay output folder?)")
    src = ReplaySource(missions)
    usvs = src.info.robots("usv")
    if len(usvs) != 1:
        raise WaterlineError(f"want exactly one USV in the missions, found {usvs}")
    usv = usvs[0]
    truth = src.ground_truths(src.info.roles)
    missing = [r for r, g in truth.items() if not g]
    if missing:
        raise WaterlineError(f"no ground truth for {missing} in the missions")
    metrics = json.loads((out_dir / "metrics.json").read_text()) if (out_dir / "metrics.json").is_file() else {}
    merged = load_trajectories(out_dir, "trajectories", ".tum")
    # a restarted AUV's later segments (<robot>.boot<k>) are scored against that AUV's ground truth
    truth |= {name: truth[base_robot(name)] for name in merged if name not in truth and base_robot(name) in truth}
    unmerged = [r for r in metrics.get("unmerged_auvs", [])]
    result: dict[str, Any] = {"multi_robot": evaluate_trajectories(merged, truth, usv, own_frame=unmerged)}
    for name in ("dead_reckoning", "single_robot"):
        est = load_trajectories(out_dir, "baselines", f".{name}.tum")
        result[name] = evaluate_trajectories(est, truth, usv, own_frame=list(est))
    closures = json.loads((out_dir / "closures.json").read_text()) if (out_dir / "closures.json").is_file() else []
    errors = closure_errors(closures, truth, usv)
    correct = closure_verdicts(errors)
    result["loop_closures"] = closure_scores(closures, correct)
    result["loop_closures"]["correct"] = correct  # per entry of closures.json
    result["loop_closures"]["errors"] = errors.tolist()
    result["loop_closures"]["per_robot"] = {
        r: closure_scores(
            [c for c in closures if c["robot"] == r], [ok for c, ok in zip(closures, correct, strict=True) if c["robot"] == r]
        )
        for r in sorted({c["robot"] for c in closures})
    }
    for name in ("inter_auv_closures", "revisit_closures"):  # sonar to sonar between AUVs; each robot with itself
        path = out_dir / f"{name}.json"
        rows = json.loads(path.read_text()) if path.is_file() else []
        verdicts = closure_verdicts(pair_closure_errors(rows, truth))
        result[name] = closure_scores(rows, verdicts) | {"correct": verdicts}
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2) + "\n")
    write_truth(out_dir, {r: truth[r] for r in src.info.roles})
    _plots(out_dir, merged, truth, usv, result)
    return result


def _plots(
    out_dir: Path,
    merged: Mapping[str, Trajectory],
    truth: Mapping[str, Sequence[GroundTruthPose]],
    usv: str,
    result: Mapping[str, Any],
) -> None:
    """Per AUV, like the paper's figure: ``eval_<auv>.png`` (truth, dead reckoning, single-robot and
    multi-robot trajectories) and ``eval_<auv>_error.png`` (each one's position error over mission time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    usv_align = fit_se2(merged[usv].xy, truth_at(truth[usv], merged[usv].stamp)[:, :2]) if merged.get(usv) else (0.0, 0.0, 0.0)
    baselines = {n: load_trajectories(out_dir, "baselines", f".{n}.tum") for n in ("dead_reckoning", "single_robot")}
    for robot in sorted(r for r in merged if r != usv):
        t0 = truth[robot][0].t_ns * 1e-9
        curves: list[tuple[str, str, FloatArray, FloatArray, FloatArray]] = []  # label, colour, t (s), aligned xy, true xy
        for name, colour in (("dead_reckoning", "tab:orange"), ("single_robot", "tab:purple")):
            est = baselines[name].get(robot)
            if est:
                xy, true_xy = est.xy, truth_at(truth[robot], est.stamp)[:, :2]
                curves.append(
                    (name.replace("_", " "), colour, est.stamp - t0, transform_points_2d(fit_se2(xy, true_xy), xy), true_xy)
                )
        xy, true_xy = merged[robot].xy, truth_at(truth[robot], merged[robot].stamp)[:, :2]
        in_usv = result["multi_robot"].get(robot, {}).get("in_usv_frame", False)
        al = usv_align if in_usv else fit_se2(xy, true_xy)
        curves.append(
            (
                "multi-robot" if in_usv else "multi-robot (not merged)",
                "tab:blue",
                merged[robot].stamp - t0,
                transform_points_2d(al, xy),
                true_xy,
            )
        )

        fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
        gt = np.array([g.xyz[:2] for g in truth[robot]])
        ax.plot(gt[:, 0], gt[:, 1], "k-", lw=1.2, label="ground truth")
        for label, colour, _, est_xy, _ in curves:
            ax.plot(*est_xy.T, "-", color=colour, lw=1.6 if label.startswith("multi") else 1.0, label=label)
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{robot}: trajectories against ground truth")
        fig.savefig(out_dir / f"eval_{robot}.png", bbox_inches="tight")
        plt.close(fig)

        fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
        for label, colour, t, est_xy, true_xy in curves:
            ax.plot(t, position_errors(est_xy, true_xy), "-", color=colour, lw=1.2, label=label)
        ax.set_xlabel("mission time (s)")
        ax.set_ylabel("position error (m)")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{robot}: horizontal position error against ground truth")
        fig.savefig(out_dir / f"eval_{robot}_error.png", bbox_inches="tight")
        plt.close(fig)
