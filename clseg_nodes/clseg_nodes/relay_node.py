"""relay: republishes every message of one topic on another, as raw CDR bytes (no deserialisation).

Useful to bridge a driver's topic names into the clseg layout and as a transport probe.

Subscribed topics
  input (<message_type>)   messages to forward.
Published topics
  output (<message_type>)  the same messages, byte for byte.
Parameters
  message_type (string, required, read-only)  e.g. "sensor_msgs/msg/Image".
  reliable (bool, true, read-only)            reliable QoS on both sides; false = best effort.
  depth (int, 10, read-only)                  QoS history depth.
  report_period (double, 5.0)                 seconds between throughput log lines; 0 = off.
"""
from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from clseg_nodes.node_runtime import declare, message_class, run


class RelayNode(Node):
    def __init__(self) -> None:
        super().__init__("relay")
        type_name = declare(self, "message_type", "", "Type to relay, e.g. sensor_msgs/msg/Image",
                            read_only=True)
        reliable = declare(self, "reliable", True, "Reliable QoS (false: best effort)", read_only=True)
        depth = declare(self, "depth", 10, "QoS history depth", read_only=True, int_range=(1, 1000))
        period = declare(self, "report_period", 5.0, "Seconds between throughput logs (0 = off)",
                         float_range=(0.0, 3600.0))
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
            self.create_timer(period, self._report, clock=Clock(clock_type=ClockType.STEADY_TIME))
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
