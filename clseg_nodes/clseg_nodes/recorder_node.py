"""recorder: writes topics to a rosbag2 MCAP bag (any types, clseg_msgs included), for bag-out runs.

Messages are stored as the raw CDR bytes received, with the receive time of the node's clock
(the bag time under `use_sim_time`). Every `flush_period` seconds the pending chunk is written
and flushed to disk, so a crash loses at most that much; `./clseg bag repair BAG` turns such an
interrupted recording into a complete bag. On Ctrl-C / SIGTERM the bag is closed properly.

Loss is counted, not guessed: every received message carries its publisher's sequence number (DDS
publication sequence number); a gap in it on a topic with one publisher is a message that publisher
sent and the recorder never got (its queue overflowed, or the network dropped it). Loss is warned
about as it happens (at most every 5 s per topic) and summarised per topic when the bag is closed;
the counts are also stored in the bag's metadata.yaml (custom_data `clseg.received.<topic>`,
`clseg.lost.<topic>`, `clseg.first_sequence.<topic>`), so a tool reads them without parsing logs.
Messages before the first one received are not counted as lost (a recorder that joins late cannot
tell them from messages never meant for it); `first_sequence` says how many there were.

Subscribed topics
  the `topics` parameter, or every topic in the graph (discovered on a period) when it is empty.
Parameters: the table in clseg_nodes/params/recorder.py (the node declares from it; reference page:
docs/nodes/recorder.md).
Published topics
  frame_acks (clseg_msgs/FrameAck)       only when ack_topic is set.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import cast

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter

from clseg_core.io.bag_io import header_stamp_ns, typestore
from clseg_core.io.sequence_loss import LossCounter
from clseg_msgs.msg import FrameAck
from clseg_nodes.params.recorder import PARAMS
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, message_class, run, steady_clock
from clseg_nodes.qos import pipeline

_ZERO = QosTime(0, 0)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        p = declare_table(self, PARAMS)
        out = p["output"]
        self.wanted = [t for t in p["topics"] if t]
        self.exclude = set(p["exclude"])
        flush = p["flush_period"]
        discovery = p["discovery_period"]
        self.ack_topic = p["ack_topic"]
        self.compression = p["compression"]
        self.queue_depth = p["queue_depth"]
        self.ack_pub = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100)) if self.ack_topic else None
        if not out:
            raise ValueError("parameter 'output' is required: the bag directory to create")
        self.path = Path(out)
        if self.path.exists():
            raise ValueError(f"output {self.path} exists already; choose a new directory")
        self.writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.compression == "zstd":
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.writer.open()
        self.subs: dict[str, object] = {}
        self.conns: dict[str, Connection] = {}
        self.counts: dict[str, int] = {}
        self.loss: dict[str, LossCounter] = {}
        self._dirty = False
        self._closed = False
        # Wall-clock timers: under use_sim_time the ROS clock stands still until /clock arrives.
        steady = steady_clock()
        self.create_timer(flush, self._flush, clock=steady)
        self.create_timer(discovery, self._discover, clock=steady)
        self._discover()
        self.get_logger().info(f"recording {'all topics' if not self.wanted else self.wanted} to {self.path}")

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic in self.exclude or (self.wanted and topic not in self.wanted):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = types[0]
            try:
                msg_cls = message_class(msgtype)
                ts = typestore()
                ts.hash_rihs01(msgtype)
            except Exception as exc:  # noqa: BLE001 - unknown type: say so once, do not record
                self.get_logger().warning(f"not recording {topic}: type {msgtype} unknown here ({exc})")
                self.exclude.add(topic)
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            # Transient local: latched topics (depth 1) and clseg's pipeline topics (a history of
            # several, qos.pipeline); the graph does not say which, so the queue stays deep for both.
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(depth=self.queue_depth, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            offered = Qos(QosHistory.KEEP_LAST, 10,
                          QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
                          QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
                          _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=typestore(),
                                                           offered_qos_profiles=[offered])
            self.counts[topic] = 0
            self.loss[topic] = LossCounter()
            # Two required parameters: rclpy then passes the MessageInfo (with the sequence number) too.
            def on_msg(raw: bytes, info: dict, t: str = topic) -> None:
                self._on_msg(t, raw, info)
            self.subs[topic] = self.create_subscription(msg_cls, topic, on_msg,  # type: ignore[arg-type]  # rclpy's hint omits the (msg, info) form
                                                        qos, raw=True)
            self.get_logger().info(f"recording {topic} ({msgtype}{', latched' if latched else ''})")

    def _on_msg(self, topic: str, raw: bytes, info: dict | None = None) -> None:
        if self._closed:
            return
        if info is not None:
            loss = self.loss[topic]
            publishers = self.count_publishers(topic) if loss.needs_publisher_count() else loss.publishers
            if loss.add(info.get("publication_sequence_number"), publishers):
                now = time.monotonic()
                if now - loss.warned_at >= 5.0:
                    loss.warned_at = now
                    self.get_logger().warning(
                        f"{topic}: {loss.lost} messages lost so far (gaps in the publisher's sequence numbers; "
                        f"{self.counts[topic] + 1} received): the recorder is not keeping up or the link drops "
                        "messages; raise queue_depth, record fewer topics, or slow the source")
        # Before the first /clock message a sim-time clock reads 0; fall back to wall time then.
        stamp = self.get_clock().now().nanoseconds or time.time_ns()
        self.writer.write(self.conns[topic], stamp, raw)
        self.counts[topic] += 1
        self._dirty = True
        if self.ack_pub is not None and topic == self.ack_topic:
            stamp = header_stamp_ns(raw)
            ack = FrameAck(frame_index=self.counts[topic] - 1, node_name=self.get_fully_qualified_name())
            ack.header.stamp.sec, ack.header.stamp.nanosec = stamp // 10**9, stamp % 10**9
            self.ack_pub.publish(ack)

    def _flush(self) -> None:
        """Write the pending MCAP chunk and flush it, so that a crash loses at most one period."""
        if not self._dirty or self._closed:
            return
        storage = cast(McapWriter, self.writer.storage)     # open, with StoragePlugin.MCAP
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self._dirty = False

    def destroy_node(self) -> None:
        self._close()
        super().destroy_node()

    def _close(self) -> None:
        if not self._closed:
            self._closed = True
            t0 = time.monotonic()
            for t, n in self.counts.items():
                self.writer.set_custom_data(f"clseg.received.{t}", str(n))
                self.writer.set_custom_data(f"clseg.lost.{t}", str(self.loss[t].lost))
                if self.loss[t].first is not None:
                    self.writer.set_custom_data(f"clseg.first_sequence.{t}", str(self.loss[t].first))
                if self.loss[t].untracked:
                    self.writer.set_custom_data(f"clseg.loss_untracked.{t}", str(self.loss[t].untracked))
            try:
                self.writer.close()
            except OSError as exc:
                self.get_logger().error(f"could not finish {self.path} ({exc}); what was flushed is on disk: "
                                        f"run `./clseg bag repair {self.path}` once there is space")
                return
            total = sum(self.counts.values())
            lost = {t: c.lost for t, c in self.loss.items() if c.lost}
            self.get_logger().info(f"closed {self.path}: {total} messages on {len(self.counts)} topics "
                                   f"({time.monotonic() - t0:.2f} s to finish)"
                                   + (f"; LOST {sum(lost.values())} messages" if lost else "; no loss detected"))
            for t, n in sorted(lost.items()):
                self.get_logger().warning(f"{t}: {n} of {n + self.counts[t]} messages sent were not recorded")


def main(args: list[str] | None = None) -> int:
    return run(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
