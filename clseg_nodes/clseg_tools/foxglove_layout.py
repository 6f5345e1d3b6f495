"""The Foxglove app layout for the foxglove_bridge node's channels, made with the SDK's layout
classes (`foxglove.layouts`): colour | network labels | overlay on top, pseudo labels | confidence
| 3D map (the labelled mesh and the labelled cloud in their own colours, following `map`) below.

    python -m clseg_tools.foxglove_layout [--out params/foxglove_layout.json]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import foxglove.layouts as fl

from clseg_core.common.paths import ROOT

LAYOUT_FILE = ROOT / "params" / "foxglove_layout.json"


def _image(topic: str, title: str) -> fl.SplitItem:
    return fl.SplitItem(content=fl.ImagePanel(title=title, config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=topic))))


def layout_json() -> str:
    three_d = fl.ThreeDeePanel(title="semantic map", config=fl.ThreeDeeConfig(
        follow_tf="map", topics={
            "/semantic_map/mesh": fl.BaseRendererSceneUpdateTopicSettings(visible=True, compute_vertex_normals=True),
            "/semantic_map/cloud": fl.BaseRendererPointCloudTopicSettings(
                visible=True, color_mode="rgba-fields", point_size=3.0)}))
    top = fl.SplitContainer(direction="row", items=[_image("/camera/color/image_raw", "colour"),
                                                    _image("/segmentation/labels", "network labels"),
                                                    _image("/segmentation/overlay", "overlay")])
    bottom = fl.SplitContainer(direction="row", items=[_image("/pseudo_labels", "pseudo labels"),
                                                       _image("/pseudo_labels/confidence", "pseudo-label confidence"),
                                                       fl.SplitItem(proportion=1.5, content=three_d)])
    layout = fl.Layout(content=fl.SplitContainer(direction="column", items=[fl.SplitItem(content=top),
                                                                            fl.SplitItem(content=bottom)]))
    return layout.to_json() + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=LAYOUT_FILE)
    args = ap.parse_args(argv)
    args.out.write_text(layout_json())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
