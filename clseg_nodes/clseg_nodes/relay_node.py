"""relay: republishes every message of one topic on another, as raw CDR bytes (no deserialisation).

Useful to bridge a driver's topic names into the clseg layout and as a transport probe.

Subscribed topics
  input (<message_type>)   messages to forward.
Published topics
  output (<message_type>)  the same messages, byte for byte.
Parameters: the table in clseg_nodes/params/relay.py (the node declares from it; reference page:
docs/nodes/relay.md)."""
from __future__ import annotations

import time

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from clseg_nodes.params.relay import PARAMS
from clseg_nodes.runtime.node import declare_table, message_class, run, steady_clock


class RelayNode(Node):
    def __init__(self) -> None:
        super().__init__("relay")
        p = declare_table(self, PARAMS)
        type_name = p["message_type"]
        reliable = p["reliable"]
        depth = p["depth"]
        period = p["report_period"]
        if not type_name:
            raise ValueError("parameter 'message_type' is required, e.g. message_type:=sensor_msgs/msg/Image")
        msg_type = message_class(type_name)
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self._pub = self.create_publisher(msg_type, "output", qos)
        self._sub = self.create_subscription(msg_type, "input", self._forward, qos, raw=True)
        self._count = 0
        self._bytes = 0
        self._last_report = time.monotonic()
        if period > 0:
            self.create_timer(period, self._report, clock=steady_clock())
        self.get_logger().info(f"relaying {type_name}: {self._sub.topic_name} -> {self._pub.topic_name}")

    def _forward(self, raw: bytes) -> None:
        self._pub.publish(raw)
        self._count += 1
        self._bytes += len(raw)

    def _report(self) -> None:
        now = time.monotonic()
        dt = now - self._last_report
        if self._count:
            self.get_logger().info(
                f"{self._count} msgs in {dt:.1f} s ({self._count / dt:.1f} Hz, {self._bytes / dt / 1e6:.1f} MB/s)")
        self._count, self._bytes, self._last_report = 0, 0, now


def main(args: list[str] | None = None) -> int:
    return run(RelayNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
