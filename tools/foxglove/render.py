"""A top-down picture of ``results.mcap`` as its 3D panel shows it, drawn from the same messages.

``python -m tools.foxglove.render OUT/results.mcap --out VIEW.png [--at S]`` decodes (rosbags) the latest
``/map/lidar`` and ``/map/sonar/<auv>`` clouds in their own colours, every ``/<robot>/path`` and the
``/loop_closures`` lines published at or before S seconds after the first message (default: the end), and draws
those in frame ``map`` (x east, y north, metres).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from protocol.errors import WaterlineError
from protocol.geometry import FloatArray


@dataclass
class View:
    """What one picture shows: per cloud topic its points (N, 2) and colours (N, 4); per path topic its
    positions; the closure lines (kept, rejected) as (M, 2, 2) segments; the snapshot time (ns after the file's
    first message). Only what is in frame ``map`` is drawn (an AUV not merged is in its own frame)."""

    clouds: dict[str, tuple[FloatArray, FloatArray]] = field(default_factory=dict)
    paths: dict[str, FloatArray] = field(default_factory=dict)
    closures: dict[str, FloatArray] = field(default_factory=dict)
    t_ns: int = 0


CLOUD_POINT = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "<u4")])
"""One point of results.mcap's PointCloud2 clouds: x y z (float32) and rgba (uint32 packed, as Foxglove reads it)."""


def cloud_points(msg: Any) -> np.ndarray:
    """A results.mcap PointCloud2's points (``CLOUD_POINT`` records)."""
    return np.frombuffer(bytes(msg.data), dtype=CLOUD_POINT)


def _cloud(msg: Any) -> tuple[FloatArray, FloatArray]:
    pts = cloud_points(msg)
    rgba = pts["rgba"]
    colours = np.column_stack([(rgba >> s) & 0xFF for s in (16, 8, 0, 24)]).astype(np.float64) / 255.0
    return np.column_stack([pts["x"], pts["y"]]).astype(np.float64), colours


def read_view(results: Path, at_s: float | None = None) -> View:
    """The latest message of every drawn topic at ``at_s`` seconds after the file's first message (None: the end)."""
    if not results.is_file():
        raise WaterlineError(f"{results}: no such file")
    view = View()
    with AnyReader([results]) as reader:
        t_end = reader.start_time + (int(at_s * 1e9) if at_s is not None else reader.duration)
        for conn, t_ns, raw in reader.messages():
            topic = conn.topic
            drawn = topic.startswith("/map/") or topic.endswith("/path") or topic == "/loop_closures"
            if t_ns > t_end or not drawn:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            view.t_ns = max(view.t_ns, t_ns - reader.start_time)
            frame = msg.header.frame_id if hasattr(msg, "header") else "map"
            if frame != "map":  # an AUV not merged (yet) lives in its own frame, not drawn in the map
                view.clouds.pop(topic, None)
                view.paths.pop(topic, None)
                continue
            if topic.startswith("/map/"):
                view.clouds[topic] = _cloud(msg)
            elif topic.endswith("/path"):
                view.paths[topic] = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses]).reshape(-1, 2)
            else:
                for m in msg.markers:
                    xy = np.array([[p.x, p.y] for p in m.points]).reshape(-1, 2, 2)
                    view.closures[m.ns] = xy
    return view


def render(view: View, out: Path, title: str = "") -> None:
    """Draw ``view`` into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(9, 7), dpi=110)
    ax.set_facecolor("#1b1f24")
    for topic, (xy, colours) in sorted(view.clouds.items()):
        ax.scatter(xy[:, 0], xy[:, 1], s=1.0 if topic == "/map/lidar" else 2.0, c=colours, linewidths=0, label=topic)
    for topic, xy in sorted(view.paths.items()):
        ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=topic)
    for ns, segments in sorted(view.closures.items()):
        if len(segments):
            colour = "#2ecc40" if ns == "accepted" else "#ff4136"
            ax.add_collection(LineCollection(list(segments), colors=colour, linewidths=0.6, label=f"closures {ns}"))
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(title or f"results.mcap at {view.t_ns * 1e-9:.1f} s (frame map)")
    ax.legend(loc="upper right", fontsize=7, markerscale=4)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--out", type=Path, default=Path("results_view.png"))
    parser.add_argument("--at", type=float, default=None, help="seconds after the first message (default: the end)")
    args = parser.parse_args(argv)
    view = read_view(args.results, args.at)
    render(view, args.out)
    print(f"{args.out}: {sum(len(c[0]) for c in view.clouds.values())} map points, {len(view.paths)} paths")


if __name__ == "__main__":
    main()
