"""The result files of the USV half and how they are read back: ``trajectories/<robot>.tum``, ``metrics.json``,
``map.png`` (docs/RECORDING.md "Results"). ``results.mcap`` is written by tools.results_mcap.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import WaterlineError
from protocol.trajectory import Trajectory


@dataclass(frozen=True, slots=True)
class ClosureMarker:
    """An accepted (or rejected) inter-robot loop closure drawn between two estimated positions."""

    a: tuple[float, float]
    b: tuple[float, float]
    accepted: bool


def write_tum(path: Path, traj: Trajectory, comment: str | None = None) -> None:
    """``t x y z qx qy qz qw`` per line, full precision (repr of floats), after an optional ``#`` comment line."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [] if comment is None else [comment if comment.startswith("#") else f"# {comment}"]
    for t, (x, y, z), yaw in zip(traj.stamp, traj.xyz, traj.yaw, strict=True):
        qz, qw = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
        lines.append(" ".join(repr(float(v)) for v in (t, x, y, z, 0.0, 0.0, qz, qw)))
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def read_tum(path: Path) -> Trajectory:
    """Read a TUM file (yaw from the quaternion)."""
    if not path.is_file():
        raise WaterlineError(f"{path}: no such trajectory file")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        v = line.split()
        if len(v) != 8:
            raise WaterlineError(f"{path}:{n}: want 8 columns 't x y z qx qy qz qw', got {len(v)}")
        rows.append([float(a) for a in v])
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return Trajectory(a[:, 0].copy(), a[:, 1:4].copy(), yaw)


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o: object) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def timing_summary(samples_ms: Mapping[str, Sequence[float]]) -> dict[str, dict[str, float]]:
    """calls, mean, median, p90, p99 and max ms per module."""
    out = {}
    for k, v in samples_ms.items():
        a = np.asarray(v, dtype=np.float64)
        if a.size:
            out[k] = {
                "calls": int(a.size),
                "mean_ms": float(a.mean()),
                "median_ms": float(np.median(a)),
                "p90_ms": float(np.percentile(a, 90)),
                "p99_ms": float(np.percentile(a, 99)),
                "max_ms": float(a.max()),
            }
    return out


def plot_map(
    path: Path,
    trajectories: Mapping[str, Trajectory],
    lidar_points: NDArray[np.float64],
    sonar_points: Mapping[str, NDArray[np.float64]],
    closures: Sequence[ClosureMarker] = (),
    title: str = "merged estimate",
    truth: Mapping[str, NDArray[np.float64]] | None = None,
) -> None:
    """LiDAR and sonar maps and all trajectories in the merged frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    if len(lidar_points):
        ax.scatter(lidar_points[:, 0], lidar_points[:, 1], s=0.3, c="0.55", label="LiDAR map", rasterized=True)
    colours = plt.get_cmap("tab10")
    robots = sorted(set(trajectories) | set(sonar_points))
    colour = {r: colours(k % 10) for k, r in enumerate(robots)}
    for robot, pts in sorted(sonar_points.items()):
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], s=0.6, color=colour[robot], alpha=0.5, label=f"{robot} sonar", rasterized=True)
    for c in closures:
        ax.plot([c.a[0], c.b[0]], [c.a[1], c.b[1]], color="tab:green" if c.accepted else "tab:red", lw=0.6, alpha=0.7)
    for robot, poses in sorted(trajectories.items()):
        xy = poses.xy
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], "-", color=colour[robot], lw=1.6, label=f"{robot} estimate")
        if truth is not None and robot in truth and len(truth[robot]):
            ax.plot(truth[robot][:, 0], truth[robot][:, 1], "--", color=colour[robot], lw=0.9, alpha=0.8, label=f"{robot} truth")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=7, markerscale=8)
    ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
