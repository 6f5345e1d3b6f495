"""bandwidth: counts the messages and serialized bytes of some topics, as `ros2 topic bw` does for one.

Run on the far side of a link (the two-host evaluation runs it beside the trainer) it tells how much of
each topic crossed. Messages are taken as raw CDR bytes (never deserialised), so counting costs almost
nothing; it is one more subscriber, though, and DDS sends each subscriber its own copy.

Subscribed topics
  the `topics` parameter (each with the type the graph advertises; subscribed once it is seen).
Published topics
  none.
Parameters: the table in clseg_nodes/params/bandwidth.py (the node declares from it; reference page:
docs/nodes/bandwidth.md)."""
from __future__ import annotations

import json
import time
from functools import partial
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import QoSProfile

from clseg_core.common.files import atomic_write
from clseg_nodes.params.bandwidth import PARAMS
from clseg_nodes.runtime.node import declare_table, message_class, run, steady_clock


class BandwidthNode(Node):
    def __init__(self) -> None:
        super().__init__("bandwidth")
        p = declare_table(self, PARAMS)
        self.wanted = [t for t in p["topics"] if t]
        out = p["output"]
        period = p["report_period"]
        self.depth = p["depth"]
        if not self.wanted:
            raise ValueError("parameter 'topics' is required, e.g. topics:=[/checkpoints, /pseudo_labels]")
        self.output = Path(out) if out else None
        self.totals: dict[str, dict] = {}
        self._subs: dict = {}
        self._last = (time.monotonic(), 0)
        steady = steady_clock()
        self.create_timer(0.5, self._subscribe_new, clock=steady)
        if period > 0:
            self.create_timer(period, self._report, clock=steady)
        self.get_logger().info(f"counting {self.wanted}")

    def _subscribe_new(self) -> None:
        types = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self._subs or topic not in types:
                continue
            self.totals[topic] = {"type": types[topic][0], "messages": 0, "bytes": 0, "arrivals_s": []}
            self._subs[topic] = self.create_subscription(
                message_class(types[topic][0]), topic, partial(self._count, topic),
                QoSProfile(depth=self.depth), raw=True)

    def _count(self, topic: str, raw: bytes) -> None:
        t = self.totals[topic]
        t["messages"] += 1
        t["bytes"] += len(raw)
        t["arrivals_s"].append(round(time.monotonic(), 4))

    def _report(self) -> None:
        now = time.monotonic()
        total = sum(t["bytes"] for t in self.totals.values())
        t0, b0 = self._last
        self._last = (now, total)
        if total > b0:
            per = ", ".join(f"{k} {v['messages']} msgs {v['bytes'] / 1e6:.1f} MB" for k, v in self.totals.items())
            self.get_logger().info(f"{(total - b0) / (now - t0) / 1e6:.2f} MB/s; totals: {per}")
        self._write()

    def _write(self) -> None:
        if self.output is None:
            return
        atomic_write(self.output, json.dumps(self.totals, indent=1))

    def destroy_node(self) -> None:
        self._write()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(BandwidthNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
