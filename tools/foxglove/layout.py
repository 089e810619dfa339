"""The Foxglove layout of a run's ``results.mcap`` or live view, built with the foxglove-sdk layout classes.

Left, one tab per view of the 3D panel: the whole map (frame ``map``), then one tab per robot following its
``<robot>/base_link``, each drawing the paths, the LiDAR and sonar maps (per-robot colours from the clouds'
``rgba`` field) and the closures. Right, two plots over log time: bytes and frames the USV heard on the modem
(``/stats/link``), and per AUV the closures gated and kept by PCM (``/stats/<auv>``).
``python -m tools.foxglove.layout`` rewrites ``waterline_layout.json`` (robots usv, auv1, auv2).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

SHIPPED = Path(__file__).with_name("waterline_layout.json")
SHIPPED_ROBOTS = ("usv", "auv1", "auv2")


def layout_json(usv: str, auvs: Sequence[str]) -> str:
    """The layout as Foxglove's JSON, for a USV and its AUVs."""
    from foxglove import layouts as fl

    cloud = fl.BaseRendererPointCloudTopicSettings(visible=True, color_mode="rgba-fields", point_size=3.0)
    topics: dict[str, fl.BaseRendererTopicSettings] = {"/map/lidar": cloud, "/loop_closures": fl.BaseRendererRosMarkerTopicSettings(visible=True)}
    for r in (usv, *auvs):
        topics[f"/{r}/path"] = fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.2)
    for r in auvs:
        topics[f"/map/sonar/{r}"] = cloud
    scene = fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(show_label=True, axis_size=1.0, enable_preloading=True))

    def three_d(follow: str, mode: str) -> fl.ThreeDeePanel:
        return fl.ThreeDeePanel(config=fl.ThreeDeeConfig(scene=scene, topics=topics, follow_tf=follow, follow_mode=mode))  # type: ignore[arg-type]

    tabs = [fl.TabItem(title="map", content=three_d("map", "follow-none"))]
    tabs += [fl.TabItem(title=r, content=three_d(f"{r}/base_link", "follow-position")) for r in (usv, *auvs)]
    link = fl.PlotPanel(title="link use", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/stats/link.bytes_heard", label="bytes heard", timestamp_method="receiveTime"),
        fl.PlotSeries(value="/stats/link.frames_accepted", label="frames accepted", timestamp_method="receiveTime"),
        *[fl.PlotSeries(value=f"/stats/{r}.link_bytes_sent", label=f"{r} bytes sent (simulated link)", timestamp_method="receiveTime") for r in auvs],
    ], show_legend=True, y_axis_label="bytes / frames"))
    closures = fl.PlotPanel(title="closures", config=fl.PlotConfig(paths=[
        s for r in auvs for s in (
            fl.PlotSeries(value=f"/stats/{r}.closures_gated", label=f"{r} gated", timestamp_method="receiveTime"),
            fl.PlotSeries(value=f"/stats/{r}.closures_kept", label=f"{r} kept (PCM)", timestamp_method="receiveTime"))
    ], show_legend=True, y_axis_label="closures"))
    plots = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=1, content=link), fl.SplitItem(proportion=1, content=closures)])
    content = fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=2, content=fl.TabContainer(tabs=tabs)),
                                                         fl.SplitItem(proportion=1, content=plots)])
    return json.dumps(json.loads(fl.Layout(content=content).to_json()), indent=2)


def main() -> None:
    SHIPPED.write_text(layout_json(SHIPPED_ROBOTS[0], SHIPPED_ROBOTS[1:]) + "\n")
    sys.stdout.write(f"{SHIPPED}\n")


if __name__ == "__main__":
    main()
