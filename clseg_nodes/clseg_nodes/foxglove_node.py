"""foxglove_bridge: live viewing in the Foxglove app over its WebSocket protocol, with the
`foxglove-sdk` PyPI package (ROS's foxglove_bridge is a C++ package that is not on PyPI).

The node subscribes to the graph's colour images, network labels, overlay, pseudo labels, map
cloud and map mesh, converts each to a Foxglove message (`clseg_nodes/conversions/foxglove.py`) and
logs it on a channel of the SDK's WebSocket server; the SDK sends it to every connected client that
subscribed to that channel (and drops it, cheaply, when none did). Connect the app to
`ws://<host>:<port>` and load `params/foxglove_layout.json` (colour, labels, pseudo labels,
confidence, 3D map: mesh and cloud).

Subscribed topics (volatile, depth 2: a viewer never holds the pipeline back)
  color/image_raw (sensor_msgs/Image)                 -> channel /camera/color/image_raw (rgb8)
  segmentation/labels (sensor_msgs/Image mono8)       -> /segmentation/labels (palette colours, rgb8)
  segmentation/overlay (sensor_msgs/Image rgb8)       -> /segmentation/overlay (with_overlay)
  pseudo_labels (clseg_msgs/PseudoLabel)              -> /pseudo_labels (palette colours) and
                                                         /pseudo_labels/confidence (mono8, 255 = 1.0)
  semantic_map/cloud (sensor_msgs/PointCloud2)        -> /semantic_map/cloud (foxglove.PointCloud, rgba fields)
  semantic_map/mesh (visualization_msgs/Marker)       -> /semantic_map/mesh (foxglove.SceneUpdate: one entity with
                                                         an indexed TriangleListPrimitive, per-vertex colours;
                                                         a DELETE marker -> a deletion)
Published topics: none (the WebSocket server is the output).
Parameters: the table in clseg_nodes/params/foxglove_bridge.py (reference page: docs/nodes/foxglove_bridge.md).
"""
from __future__ import annotations

import time
from typing import Any, Callable

import foxglove
from foxglove.channels import PointCloudChannel, RawImageChannel, SceneUpdateChannel
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import Marker

from clseg_msgs.msg import PseudoLabel
from clseg_nodes.conversions import foxglove as fc
from clseg_nodes.conversions.core import ConversionError, stamp_ns
from clseg_nodes.runtime.node import declare_table, run, steady_clock
from clseg_nodes.params.foxglove_bridge import PARAMS

VIEWER_QOS = QoSProfile(depth=2)  # volatile, reliable: matches the pipeline's transient-local writers


class FoxgloveBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("foxglove_bridge")
        p = declare_table(self, PARAMS)
        self.min_period = 1.0 / p["max_image_rate"] if p["max_image_rate"] > 0 else 0.0
        self.server = foxglove.start_server(name="clseg", host=p["host"], port=p["port"])
        self.port = self.server.port
        self.channels: dict[str, Any] = {}
        self.last: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.bad: dict[str, int] = {}
        images = [("color/image_raw", "/camera/color/image_raw", fc.colour_image),
                  ("segmentation/labels", "/segmentation/labels", fc.label_image)]
        if p["with_overlay"]:
            images.append(("segmentation/overlay", "/segmentation/overlay", fc.colour_image))
        for topic, channel, convert in images:
            self.channels[channel] = RawImageChannel(channel)
            self.create_subscription(Image, topic, self._forward(channel, convert), VIEWER_QOS)
        for channel in ("/pseudo_labels", "/pseudo_labels/confidence"):
            self.channels[channel] = RawImageChannel(channel)
        self.create_subscription(PseudoLabel, "pseudo_labels", self._on_pseudo_label, VIEWER_QOS)
        self.channels["/semantic_map/cloud"] = PointCloudChannel("/semantic_map/cloud")
        self.create_subscription(PointCloud2, "semantic_map/cloud", self._forward("/semantic_map/cloud", fc.map_cloud,
                                                                                  limit=False), VIEWER_QOS)
        self.channels["/semantic_map/mesh"] = SceneUpdateChannel("/semantic_map/mesh")
        self.create_subscription(Marker, "semantic_map/mesh", self._forward("/semantic_map/mesh", fc.map_mesh,
                                                                            limit=False), VIEWER_QOS)
        self.create_timer(10.0, self._report, clock=steady_clock())
        self.get_logger().info(f"Foxglove WebSocket server on ws://{p['host']}:{self.port} "
                               f"({len(self.channels)} channels; open it in the app with params/foxglove_layout.json)")

    def _due(self, channel: str) -> bool:
        now = time.monotonic()
        if self.min_period and now - self.last.get(channel, -1e9) < self.min_period:
            return False
        self.last[channel] = now
        return True

    def _log(self, channel: str, message: Any, header) -> None:
        self.channels[channel].log(message, log_time=stamp_ns(header.stamp))
        self.counts[channel] = self.counts.get(channel, 0) + 1

    def _forward(self, channel: str, convert: Callable[[Any], Any], limit: bool = True) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            if limit and not self._due(channel):
                return
            try:
                self._log(channel, convert(msg), msg.header)
            except (ConversionError, ValueError) as exc:
                self._bad(channel, exc)
        return callback

    def _on_pseudo_label(self, msg: PseudoLabel) -> None:
        if not msg.label.height or not self._due("/pseudo_labels"):
            return   # hindsight labels for a remote trainer carry only the top-3
        try:
            self._log("/pseudo_labels", fc.label_image(msg.label), msg.label.header)
            if msg.confidence.height:
                self._log("/pseudo_labels/confidence", fc.confidence_image(msg.confidence), msg.confidence.header)
        except (ConversionError, ValueError) as exc:
            self._bad("/pseudo_labels", exc)

    def _bad(self, channel: str, exc: Exception) -> None:
        self.bad[channel] = self.bad.get(channel, 0) + 1
        if self.bad[channel] in (1, 10, 100) or self.bad[channel] % 1000 == 0:
            self.get_logger().warning(f"{channel}: message not forwarded ({self.bad[channel]} so far): {exc}")

    def _report(self) -> None:
        if self.counts:
            self.get_logger().info("forwarded: " + ", ".join(f"{c} {n}" for c, n in sorted(self.counts.items())))

    def destroy_node(self) -> None:
        self.server.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(FoxgloveBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
