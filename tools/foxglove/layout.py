"""The Foxglove layout of a run's ``results.mcap`` or live view, built with the foxglove-sdk layout classes.

Left, one tab per view of the 3D panel: the whole map (frame ``map``), then one tab per robot following its
``<robot>/base_link``, each drawing the paths, the LiDAR and sonar maps (per-robot colours from the clouds'
``rgba`` field) and the closures. Right, two plots over log time: bytes and frames the USV heard on the modem
(``/stats/link``), and per AUV the closures gated and kept by PCM (``/stats/<auv>``).
The file is in the form the Foxglove app exports and imports ("Import from file": ``configById`` with each
panel's config, and the ``layout`` tree of splits); the SDK's own layout tree is converted to it.
``python -m tools.foxglove.layout`` rewrites ``waterline_layout.json`` (robots usv, auv1, auv2).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

SHIPPED = Path(__file__).with_name("waterline_layout.json")
SHIPPED_ROBOTS = ("usv", "auv1", "auv2")
_APP_PANEL = {"ThreeDee": "3D", "Plot": "Plot"}  # the SDK's panel types -> the app's panel id prefixes


def _app_layout(node: dict[str, Any], config_by_id: dict[str, Any], name: str) -> Any:
    """The SDK's container tree as the app's: panel ids into ``config_by_id``, splits of two as mosaic nodes."""
    if node["type"] == "panel":
        pid = f"{_APP_PANEL[node['panelType']]}!{name}"
        config_by_id[pid] = node["config"] | ({"foxglovePanelTitle": node["title"]} if node.get("title") else {})
        return pid
    if node["type"] == "tabs":
        tabs = [
            {"title": t["title"], "layout": _app_layout(t["content"], config_by_id, f"{name}-{t['title']}")} for t in node["tabs"]
        ]
        config_by_id[f"Tab!{name}"] = {"activeTabIdx": node.get("selectedTabIndex", 0), "tabs": tabs}
        return f"Tab!{name}"
    first, second = node["items"]  # a split of two
    total = first["proportion"] + second["proportion"]
    return {
        "first": _app_layout(first["content"], config_by_id, f"{name}a"),
        "second": _app_layout(second["content"], config_by_id, f"{name}b"),
        "direction": node["direction"],
        "splitPercentage": round(100.0 * first["proportion"] / total, 1),
    }


def layout_json(usv: str, auvs: Sequence[str]) -> str:
    """The layout as Foxglove's JSON, for a USV and its AUVs."""
    from foxglove import layouts as fl

    cloud = fl.BaseRendererPointCloudTopicSettings(visible=True, color_mode="rgba-fields", point_size=3.0)
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        "/map/lidar": cloud,
        "/loop_closures": fl.BaseRendererRosMarkerTopicSettings(visible=True),
    }
    for r in (usv, *auvs):
        topics[f"/{r}/path"] = fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.2)
    for r in auvs:
        topics[f"/map/sonar/{r}"] = cloud
    scene = fl.BaseRendererSceneSettings(
        transforms=fl.BaseRendererTransforms(show_label=True, axis_size=1.0, enable_preloading=True)
    )

    def three_d(follow: str, mode: str) -> fl.ThreeDeePanel:
        return fl.ThreeDeePanel(config=fl.ThreeDeeConfig(scene=scene, topics=topics, follow_tf=follow, follow_mode=mode))  # type: ignore[arg-type]

    tabs = [fl.TabItem(title="map", content=three_d("map", "follow-none"))]
    tabs += [fl.TabItem(title=r, content=three_d(f"{r}/base_link", "follow-position")) for r in (usv, *auvs)]
    link = fl.PlotPanel(
        title="link use",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value="/stats/link.bytes_heard", enabled=True, label="bytes heard", timestamp_method="receiveTime"),
                fl.PlotSeries(
                    value="/stats/link.frames_accepted", enabled=True, label="frames accepted", timestamp_method="receiveTime"
                ),
                *[
                    fl.PlotSeries(
                        value=f"/stats/{r}.link_bytes_sent",
                        enabled=True,
                        label=f"{r} bytes sent (simulated link)",
                        timestamp_method="receiveTime",
                    )
                    for r in auvs
                ],
            ],
            show_legend=True,
            y_axis_label="bytes / frames",
        ),
    )
    closures = fl.PlotPanel(
        title="closures",
        config=fl.PlotConfig(
            paths=[
                s
                for r in auvs
                for s in (
                    fl.PlotSeries(
                        value=f"/stats/{r}.closures_gated", enabled=True, label=f"{r} gated", timestamp_method="receiveTime"
                    ),
                    fl.PlotSeries(
                        value=f"/stats/{r}.closures_kept", enabled=True, label=f"{r} kept (PCM)", timestamp_method="receiveTime"
                    ),
                )
            ],
            show_legend=True,
            y_axis_label="closures",
        ),
    )
    plots = fl.SplitContainer(
        direction="column", items=[fl.SplitItem(proportion=1, content=link), fl.SplitItem(proportion=1, content=closures)]
    )
    content = fl.SplitContainer(
        direction="row",
        items=[fl.SplitItem(proportion=2, content=fl.TabContainer(tabs=tabs)), fl.SplitItem(proportion=1, content=plots)],
    )
    config_by_id: dict[str, Any] = {}
    tree = _app_layout(json.loads(fl.Layout(content=content).to_json())["content"], config_by_id, "waterline")
    return json.dumps(
        {"configById": config_by_id, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1.0}, "layout": tree},
        indent=2,
    )


def main() -> None:
    SHIPPED.write_text(layout_json(SHIPPED_ROBOTS[0], SHIPPED_ROBOTS[1:]) + "\n")
    sys.stdout.write(f"{SHIPPED}\n")


if __name__ == "__main__":
    main()
