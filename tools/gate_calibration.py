"""Choose the registration's acceptance gates from evaluated runs of train missions.

Each registration a replay tried is in its ``closures.json`` with what the registration measured (overlap O_s,
target-side overlap O_t, ambiguity, conditioning) and, after ``waterline eval``, whether it matched the truth
(``eval.json``: ``loop_closures.correct`` and ``errors``). ``calibrate`` sweeps the gates over a grid and keeps the loosest
combination whose gated registrations are still correct at ``precision`` or better on those runs: what passes
the gates then goes to PCM, which keeps only mutually consistent closures. Run it on train seeds only; the
chosen values are then reported on test seeds. ``accuracy_sigmas`` is the spread of the correct registrations'
errors, the closures' accuracy beyond what the fit's residuals show (``registration.accuracy_sigmas``).
``guided_overlap_min`` is the same precision rule on the registrations made around the estimate once an AUV
joined the frame that pass the other gates (``registration.guided_overlap_min``), and
``dead_reckoning_step_sigmas`` the RMS error of the AUVs' dead reckoning over one keyframe step against the truth
(``graph.min_odometry_sigmas``): the EKF's own covariance treats the compass as white noise, which a magnetic
disturbance along a structure is not.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.errors import WaterlineError
from protocol.geometry import FloatArray, wrap_angle

OVERLAP = tuple(np.round(np.arange(0.30, 0.96, 0.05), 2).tolist())
AMBIGUITY = (*np.round(np.arange(0.60, 0.99, 0.02), 2).tolist(), 1.0)
CONDITIONING = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)
TARGET_OVERLAP = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)


@dataclass(frozen=True, slots=True)
class Attempts:
    """The global (unguided) registrations of some runs: their measurements and whether each was correct."""

    overlap: FloatArray
    target_overlap: FloatArray
    ambiguity: FloatArray
    conditioning: FloatArray
    correct: np.ndarray
    errors: FloatArray  # (N, 3) x, y (m), theta (rad) against the truth, in the true source keyframe's frame


@dataclass(frozen=True, slots=True)
class Gates:
    """One combination of gates and what it passes on the calibration runs."""

    overlap_min: float
    ambiguity_max: float
    conditioning_min: float
    target_overlap_min: float
    passed_correct: int
    passed_wrong: int
    correct: int  # correct registrations in all

    @property
    def precision(self) -> float:
        n = self.passed_correct + self.passed_wrong
        return self.passed_correct / n if n else 1.0

    @property
    def recall(self) -> float:
        return self.passed_correct / self.correct if self.correct else 0.0

    def as_config(self) -> dict[str, float]:
        """The ``usv.registration`` fields these gates set."""
        return {
            "overlap_min": self.overlap_min,
            "ambiguity_max": self.ambiguity_max,
            "conditioning_min": self.conditioning_min,
            "target_overlap_min": self.target_overlap_min,
        }


def load_attempts(run_dirs: Sequence[Path], guided: bool = False) -> Attempts:
    """The global registrations (``guided``: those with an initial guess) of evaluated replay folders
    (``closures.json`` and ``eval.json`` in each)."""
    rows: list[tuple[float, ...]] = []
    for run in run_dirs:
        closures_path, eval_path = run / "closures.json", run / "eval.json"
        if not closures_path.is_file() or not eval_path.is_file():
            raise WaterlineError(f"{run}: want closures.json and eval.json (run `waterline eval` on it first)")
        closures = json.loads(closures_path.read_text())
        labels = json.loads(eval_path.read_text())["loop_closures"]
        correct, errors = labels.get("correct"), labels.get("errors")
        if correct is None or errors is None or len(correct) != len(closures) or len(errors) != len(closures):
            raise WaterlineError(f"{run}: eval.json does not label every closure (re-run `waterline eval`)")
        for c, ok, err in zip(closures, correct, errors, strict=True):
            if "ambiguity" not in c:
                raise WaterlineError(f"{run}: closures.json lacks the registration's ambiguity (an older replay)")
            if c["guided"] == guided:
                rows.append((c["overlap"], c["target_overlap"], c["ambiguity"], c["conditioning"], float(ok), *err))
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    return Attempts(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4].astype(bool), a[:, 5:8])


def passing(
    attempts: Attempts, overlap_min: float, ambiguity_max: float, conditioning_min: float, target_overlap_min: float
) -> np.ndarray:
    """(N,) True for the registrations these gates pass."""
    return (
        (attempts.overlap >= overlap_min)
        & (attempts.ambiguity <= ambiguity_max)
        & (attempts.conditioning >= conditioning_min)
        & (attempts.target_overlap >= target_overlap_min)
    )


def sweep(attempts: Attempts) -> list[Gates]:
    """Every combination of the grid with what it passes."""
    out = []
    n_correct = int(attempts.correct.sum())
    for o, a, c, t in itertools.product(OVERLAP, AMBIGUITY, CONDITIONING, TARGET_OVERLAP):
        ok = passing(attempts, o, a, c, t)
        good = int((ok & attempts.correct).sum())
        out.append(Gates(o, a, c, t, good, int(ok.sum()) - good, n_correct))
    return out


def accuracy_sigmas(attempts: Attempts) -> tuple[float, float, float]:
    """RMS error per axis (x, y m; theta rad) of the correct registrations: their accuracy beyond the fit's own."""
    err = attempts.errors[attempts.correct]
    if len(err) == 0:
        raise WaterlineError("no correct registration among the calibration runs: nothing to calibrate on")
    rms = np.sqrt(np.mean(err**2, axis=0))
    return float(rms[0]), float(rms[1]), float(rms[2])


def calibrate(attempts: Attempts, precision: float) -> Gates:
    """The combination passing the most correct registrations at ``precision`` or better (ties: the fewest wrong,
    then the loosest overlap gate)."""
    if not attempts.correct.any():
        raise WaterlineError("no correct registration among the calibration runs: nothing to calibrate on")
    fit = [g for g in sweep(attempts) if g.precision >= precision and g.passed_correct > 0]
    if not fit:
        raise WaterlineError(f"no combination of gates reaches precision {precision} on these runs")
    return max(fit, key=lambda g: (g.passed_correct, -g.passed_wrong, -g.overlap_min))


def guided_overlap_min(guided: Attempts, precision: float, gates: Gates | None = None) -> float | None:
    """The loosest overlap gate (of the ``OVERLAP`` grid) whose guided registrations are correct at ``precision`` or
    better, among those that pass ``gates``' other gates (ambiguity, conditioning, target overlap: they apply around a
    guess too); None when the runs hold no correct guided registration (no AUV joined a frame)."""
    others = np.ones(len(guided.correct), dtype=bool)
    if gates is not None:
        others = passing(guided, -np.inf, gates.ambiguity_max, gates.conditioning_min, gates.target_overlap_min)
    if not guided.correct[others].any():
        return None
    for o in OVERLAP:
        passed = others & (guided.overlap >= o)
        if passed.any() and float(guided.correct[passed].mean()) >= precision:
            return float(o)
    return None


def dead_reckoning_step_sigmas(run_dirs: Sequence[Path]) -> tuple[float, float, float]:
    """RMS error (x, y m in the first keyframe's frame; theta rad) of every AUV's dead reckoning between consecutive
    keyframes against the truth: ``baselines/<auv>.dead_reckoning.tum`` and ``truth/<auv>.tum`` (``waterline eval``)."""
    from onboard_usv.outputs import read_tum
    from onboard_usv.segments import base_robot
    from tools.evaluate import load_trajectories

    errors = []
    for run in run_dirs:
        for name, dr in load_trajectories(run, "baselines", ".dead_reckoning.tum").items():
            truth_path = run / "truth" / f"{base_robot(name)}.tum"  # a restarted AUV's segments share its truth
            if not truth_path.is_file():
                raise WaterlineError(f"{run}: no {truth_path.name} (run `waterline eval` on it first)")
            truth = read_tum(truth_path)
            if len(dr.stamp) < 2:
                continue
            k = np.clip(np.searchsorted(truth.stamp, dr.stamp), 0, len(truth.stamp) - 1)
            errors.append(_step_errors(dr.xyz[:, :2], dr.yaw) - _step_errors(truth.xyz[k, :2], truth.yaw[k]))
    if not errors:
        raise WaterlineError("no AUV dead reckoning with two keyframes among the calibration runs")
    err = np.concatenate(errors)
    err[:, 2] = wrap_angle(err[:, 2])
    rms = np.sqrt(np.mean(err**2, axis=0))
    return float(rms[0]), float(rms[1]), float(rms[2])


def _step_errors(xy: FloatArray, yaw: FloatArray) -> FloatArray:
    """(N-1, 3) motion from each pose to the next in the first one's frame."""
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    d = np.diff(xy, axis=0)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], np.diff(yaw)])
