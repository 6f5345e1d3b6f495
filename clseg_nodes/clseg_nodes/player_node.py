"""player: replays a rosbag2 bag (MCAP or sqlite3) with `rosbags`; no rosbag2 installation needed.

It reads every message rosbags can read (clseg_core.io.bag_source: split recordings, bare .mcap /
.db3 files or folders holding only them, messages matched by topic and type, not by recorded QoS)
and publishes the raw CDR bytes it reads, on the recorded topic names (remap them with the usual
`-r from:=to` rules), with the recorded QoS (latched topics such as /tf_static and /task_events stay
latched), and publishes /clock with the bag time before each message, so that the graph runs with
`use_sim_time`. The node exits when the bag is done (unless `loop`), which ends a launched graph.

Lockstep mode makes offline evaluation deterministic on a slow machine: each message of
`lockstep_topic` (a frame) is published only after every node in `lockstep_nodes` has acknowledged
the previous frame on `frame_acks` (clseg_msgs/FrameAck, matched by header stamp), or any node has
acknowledged it as dropped (it rejected the frame, so nobody downstream will see it).

Subscribed topics
  frame_acks (clseg_msgs/FrameAck)   acknowledgements, used in lockstep mode.
Published topics
  every recorded topic (its recorded type and QoS), /clock (rosgraph_msgs/Clock), and
  task_events (clseg_msgs/TaskEvent, latched) when the bag has none: one task for the whole bag.
Parameters: the table in clseg_nodes/params/player.py (the node declares from it; reference page:
docs/nodes/player.md)."""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rclpy.time import Time
from rosbags.interfaces import QosDurability, QosReliability
from rosgraph_msgs.msg import Clock
from std_msgs.msg import UInt64

from clseg_core.common.run_events import RunEvents
from clseg_core.io.bag_io import BagError, header_stamp_ns, open_reader
from rclpy.serialization import deserialize_message

from clseg_msgs.msg import FrameAck, TaskEvent, TrainerStatus
from clseg_nodes.params.player import PARAMS
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, message_class, run
from clseg_nodes.qos import LATCHED, pipeline



def qos_from_bag(profiles: list) -> QoSProfile:
    """The QoS a recorded publisher offered (first profile), with rclpy's defaults where unknown."""
    if not profiles:
        return QoSProfile(depth=10)
    p = profiles[0]
    latched = p.durability == QosDurability.TRANSIENT_LOCAL
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(1, int(p.depth or 10)),
        reliability=ReliabilityPolicy.BEST_EFFORT if p.reliability == QosReliability.BEST_EFFORT
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class PlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("player")
        p = declare_table(self, PARAMS)
        self.events = RunEvents.from_env(self.get_name())   # facts for tools (clseg_core.common.run_events)
        self.bag = Path(p["bag"])
        self.rate = p["rate"]
        self.loop = p["loop"]
        self.topics = p["topics"]
        self.start_offset = p["start_offset"]
        self.start_delay = p["start_delay"]
        self.wait_for_subscribers = p["wait_for_subscribers"]
        self.end_delay = p["end_delay"]
        self.wait_for_topics = [t for t in p["wait_for_topics"] if t]
        self.wait_for_nodes = [n.lstrip("/") for n in p["wait_for_nodes"] if n]
        self.publish_clock = p["publish_clock"]
        self.lockstep = p["lockstep"]
        self.lockstep_topic = p["lockstep_topic"]
        self.lockstep_nodes = [n for n in p["lockstep_nodes"] if n]
        self.lockstep_timeout = p["lockstep_timeout"]
        self.task_id = p["task_id"]
        self.task_name = p["task_name"]
        self.gate_topic = p["task_gate_topic"]
        self.gate_timeout = p["task_gate_timeout"]
        self.weights_gate_topic = p["weights_gate_topic"]
        self.strict = p["strict"]
        self.topics = [t for t in self.topics if t]
        if not str(self.bag) or str(self.bag) == ".":
            raise ValueError("parameter 'bag' is required: the bag directory or .mcap/.db3 file to play")
        if self.lockstep and not self.lockstep_nodes:
            raise ValueError("lockstep is on but 'lockstep_nodes' is empty: name the nodes that acknowledge frames")

        self.reader = open_reader(self.bag)  # BagError with a clear message for missing/corrupt bags
        for note in self.reader.notes:
            self.get_logger().info(f"{self.bag}: {note}")
        missing = sorted(set(self.topics) - set(self.reader.topics))
        if missing:
            raise BagError(f"bag {self.bag} has no topics {missing}; it has {sorted(self.reader.topics)}")
        played = [t for name, t in self.reader.topics.items() if not self.topics or name in self.topics]
        self.topic_pubs: dict[str, PipelinePublisher] = {}
        self.skipped: dict[str, str] = {}  # topic -> why it is not played
        for t in played:
            try:
                msg_type = message_class(t.msgtype)
            except ValueError as exc:
                self.skipped[t.topic] = str(exc)
                self.get_logger().warning(f"not playing {t.topic} ({t.expected} messages): {exc}")
                continue
            self.topic_pubs[t.topic] = PipelinePublisher(self, msg_type, t.topic, qos_from_bag(t.qos))
        if not self.topic_pubs:
            raise BagError(f"bag {self.bag}: nothing to play (no topic with a known message type)")
        self.has_task_events = any(self.reader.topics[n].msgtype == "clseg_msgs/msg/TaskEvent" for n in self.topic_pubs)
        self.task_pub = None if self.has_task_events else self.create_publisher(TaskEvent, "task_events", LATCHED)
        self.clock_pub = PipelinePublisher(self, Clock, "/clock", QoSProfile(depth=10)) if self.publish_clock else None

        self._acks: dict[int, set[str]] = {}
        self._ack_cond = threading.Condition()
        if self.lockstep:
            self.create_subscription(FrameAck, "frame_acks", self._on_ack, pipeline(100))
        self._trained = -1
        self._trained_version = 0   # the trainer's checkpoint_version when it reported _trained
        self._weights_version = -1  # what the segmentation node runs (weights_gate_topic)
        if self.gate_topic:
            self.create_subscription(TrainerStatus, self.gate_topic, self._on_trainer, LATCHED)
        if self.gate_topic and self.weights_gate_topic:
            self.create_subscription(UInt64, self.weights_gate_topic, self._on_weights, LATCHED)
        self.finished = Future()
        self.stats: dict[str, Any] = {"messages": 0, "frames": 0, "bytes": 0, "ack_timeouts": 0}
        self.published: dict[str, int] = dict.fromkeys(self.topic_pubs, 0)  # this pass
        self._thread = threading.Thread(target=self._play_guarded, daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"playing {self.bag}: {len(self.topic_pubs)} topics, {sum(self.reader.expected[n] for n in self.topic_pubs)} "
            "messages, "
            f"{self.reader.duration / 1e9:.1f} s, rate {self.rate or 'max'}"
            f"{', lockstep with ' + ', '.join(self.lockstep_nodes) if self.lockstep else ''}")

    def _on_ack(self, msg: FrameAck) -> None:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        with self._ack_cond:
            # A node that rejected the frame acknowledges it as dropped: nobody downstream will.
            names = {n.lstrip("/") for n in self.lockstep_nodes} if msg.dropped else {msg.node_name.lstrip("/")}
            self._acks.setdefault(stamp, set()).update(names)
            self._ack_cond.notify_all()

    def _wait_for_acks(self, stamp: int) -> None:
        want = {n.lstrip("/") for n in self.lockstep_nodes}
        with self._ack_cond:
            ok = self._ack_cond.wait_for(lambda: want <= self._acks.get(stamp, set()) or not rclpy.ok(),
                                         self.lockstep_timeout)
            got = self._acks.pop(stamp, set())
        if not ok:
            self.stats["ack_timeouts"] += 1
            self.get_logger().warning(f"frame at {stamp} ns: no acknowledgement from {sorted(want - got)} "
                                      f"within {self.lockstep_timeout:.0f} s; going on")

    def _on_trainer(self, msg: TrainerStatus) -> None:
        with self._ack_cond:
            if int(msg.last_task_done) >= self._trained:
                self._trained = int(msg.last_task_done)
                self._trained_version = int(msg.checkpoint_version)
            self._ack_cond.notify_all()

    def _on_weights(self, msg: UInt64) -> None:
        with self._ack_cond:
            self._weights_version = int(msg.data)  # the latest: versions restart with each trainer run
            self._ack_cond.notify_all()

    def _wait_for_trainer(self, task_id: int) -> None:
        """Block until the trainer reports task_id trained (task_gate_topic)."""
        self.get_logger().info(f"task {task_id} ended: waiting for the trainer on {self.gate_topic}")
        t0 = time.monotonic()
        with self._ack_cond:
            ok = self._ack_cond.wait_for(lambda: self._trained >= task_id or not rclpy.ok(), self.gate_timeout)
        if ok and self.weights_gate_topic:
            with self._ack_cond:
                want = self._trained_version
                swapped = self._ack_cond.wait_for(lambda: self._weights_version == want or not rclpy.ok(), 60.0)
            if not swapped:
                self.get_logger().warning(f"weights version {want} not reported on {self.weights_gate_topic} within "
                                          f"60 s (it runs {self._weights_version}); going on")
        if ok:
            self.get_logger().info(f"task {task_id} trained after {time.monotonic() - t0:.1f} s; going on")
        else:
            self.get_logger().warning(f"the trainer did not report task {task_id} within {self.gate_timeout:.0f} s; "
                                      "going on")

    def _node_ready(self, name: str, namespace: str) -> bool:
        """A node is up once it has its own topics: a node joins the graph when it is created, but
        ours advertise and subscribe only at the end of their constructors, after the slow part
        (loading a network, building a map). Frames sent before that would be lost."""
        builtin = {"/rosout", "/parameter_events", "/clock"}
        try:
            topics = (self.get_publisher_names_and_types_by_node(name, namespace)
                      + self.get_subscriber_names_and_types_by_node(name, namespace))
        except Exception:  # noqa: BLE001 - the node left the graph between the two calls
            return False
        return any(t not in builtin for t, _types in topics)

    def _wait_for_nodes(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and rclpy.ok():
            present = {n: ns for n, ns in self.get_node_names_and_namespaces()}
            missing = sorted(n for n in set(self.wait_for_nodes) if n not in present or not self._node_ready(n, present[n]))
            if not missing:
                return
            time.sleep(0.1)
        raise BagError(f"nodes {missing} did not come up within {timeout:.0f} s; not playing")

    def _wait_for_subscribers(self, timeout: float) -> None:
        pubs = {p.topic_name: p for p in self.topic_pubs.values()
                if self.wait_for_subscribers or p.topic_name in self.wait_for_topics}
        unknown = sorted(set(self.wait_for_topics) - set(pubs))
        if unknown:
            raise BagError(f"wait_for_topics {unknown} are not played from {self.bag}")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and rclpy.ok():
            waiting = sorted(t for t, p in pubs.items() if p.get_subscription_count() == 0)
            if not waiting:
                return
            time.sleep(0.05)
        self.get_logger().warning(f"no subscriber after {timeout:.0f} s on {waiting}; playing anyway")

    def _wait_matched(self, timeout: float) -> None:
        """Until each played topic's publisher has matched every subscription the graph shows on it, all
        of them within `timeout` s. A node is in the graph (and `wait_for_nodes` satisfied) before DDS has
        matched its endpoints: a first message sent in that window is lost to it (seen: the first frame's
        /tf, which left pose intake waiting for a pose until the lockstep timeout)."""
        deadline = time.monotonic() + timeout
        for pub in self.topic_pubs.values():
            pub.wait_matched(max(0.0, deadline - time.monotonic()))

    def _drain(self) -> None:
        """Before exiting (which stops a launched graph), let every reliable subscriber get and
        process the last messages."""
        for pub in self.topic_pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=5))
        time.sleep(self.end_delay)

    def _play_guarded(self) -> None:
        try:
            if self.wait_for_nodes:
                self._wait_for_nodes(120.0)
            if self.wait_for_subscribers or self.wait_for_topics:
                self._wait_for_subscribers(60.0)
            time.sleep(self.start_delay)
            self._wait_matched(10.0)
            while True:
                self._play_once()
                if not self.loop or not rclpy.ok():
                    break
            self._drain()
            self.finished.set_result(self.stats)
        except Exception as exc:  # noqa: BLE001 - handed to run(), which logs it and exits 1
            self.finished.set_exception(exc)
        finally:
            self.reader.close()

    def _play_once(self) -> None:
        start = self.reader.start_time + int(self.start_offset * 1e9)
        if self.task_pub is not None:
            self._task_event(TaskEvent.EVENT_START, start)
        wall0 = time.monotonic()
        bag0 = start
        pending_frame: int | None = None
        t_first = time.monotonic()
        self.published = dict.fromkeys(self.topic_pubs, 0)
        span_ns = max(self.reader.end_time - start, 1)
        reported = 0   # percent of the bag's time span played, as run events every 5 % (a tool's progress bar)
        for conn, t, raw in self.reader.messages(list(self.topic_pubs), start=start):
            if not rclpy.ok():
                return
            pub = self.topic_pubs[conn.topic]
            is_frame = self.lockstep and conn.topic == self.lockstep_topic
            # A task event (e.g. the end of a task) must not overtake the frame before it either.
            if (is_frame or (self.lockstep and conn.msgtype == "clseg_msgs/msg/TaskEvent")) and pending_frame is not None:
                waited = time.monotonic()
                self._wait_for_acks(pending_frame)
                wall0 += time.monotonic() - waited  # do not burst after waiting
                pending_frame = None
            if self.rate > 0:
                delay = wall0 + (t - bag0) / 1e9 / self.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=Time(nanoseconds=t).to_msg()))
            data = bytes(raw)
            pub.publish(data)
            self.published[conn.topic] += 1
            self.stats["messages"] += 1
            self.stats["bytes"] += len(data)
            if conn.topic == self.lockstep_topic:
                self.stats["frames"] += 1
            percent = int(100 * (t - start) / span_ns) // 5 * 5
            if percent > reported:
                reported = percent
                self.events.emit("progress", percent=percent, frames=self.stats["frames"])
            if is_frame:
                pending_frame = header_stamp_ns(data)
            if self.gate_topic and conn.msgtype == "clseg_msgs/msg/TaskEvent":
                event = deserialize_message(data, TaskEvent)
                if event.event == TaskEvent.EVENT_END:
                    waited = time.monotonic()
                    self._wait_for_trainer(int(event.task_id))
                    wall0 += time.monotonic() - waited
        if pending_frame is not None:
            self._wait_for_acks(pending_frame)
        if reported < 100:
            self.events.emit("progress", percent=100, frames=self.stats["frames"])
        if self.task_pub is not None:
            self._task_event(TaskEvent.EVENT_END, self.reader.end_time)
            if self.gate_topic:
                self._wait_for_trainer(self.task_id)
        wall = time.monotonic() - t_first
        span = (self.reader.end_time - start) / 1e9
        self.stats["wall_s"] = wall
        self.get_logger().info(
            f"done: {self.stats['messages']} messages, {self.stats['frames']} frames in {wall:.2f} s "
            f"({self.stats['frames'] / max(wall, 1e-9):.1f} frames/s, {span / max(wall, 1e-9):.2f}x real time, "
            f"{self.stats['bytes'] / max(wall, 1e-9) / 1e6:.0f} MB/s), {self.stats['ack_timeouts']} ack timeouts")
        self.events.emit("done", messages=self.stats["messages"], frames=self.stats["frames"], wall_s=round(wall, 3),
                         ack_timeouts=self.stats["ack_timeouts"])
        self._report_shortfall(from_start=start == self.reader.start_time)

    def _report_shortfall(self, from_start: bool) -> None:
        """Per topic, what the recording claims vs what was published: a warning for each shortfall
        (an error with `strict`), so that a recording that plays only in part never passes unnoticed."""
        short = {}
        for name in sorted(set(self.reader.topics) if not self.topics else set(self.topics)):
            claimed = self.reader.expected[name]
            if name in self.skipped:
                short[name] = f"{claimed} messages not played: {self.skipped[name]}"
            elif from_start and self.published.get(name, 0) < claimed:
                short[name] = (f"{self.published[name]} of {claimed} claimed messages published: the storage holds "
                               "fewer than the recording's metadata lists (interrupted or edited recording; "
                               f"`./clseg bag info {self.bag}` shows what is readable)")
        self.stats["published"] = dict(self.published)
        self.stats["shortfall"] = short
        for name, why in short.items():
            self.get_logger().warning(f"{name}: {why}")
        if short and self.strict:
            raise BagError(f"bag {self.bag}: {len(short)} topic(s) not played in full ({', '.join(short)}); "
                           "strict is on")

    def _task_event(self, event: int, stamp_ns: int) -> None:
        msg = TaskEvent(task_id=self.task_id, task_name=self.task_name or self.bag.name, event=event)
        msg.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        msg.header.frame_id = "map"
        assert self.task_pub is not None        # called only when the bag has no task events of its own
        self.task_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run(PlayerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
