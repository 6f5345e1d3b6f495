"""pose_intake: synchronises colour, depth, camera info, the camera pose and the segmentation
network's probabilities of the same frame into one clseg_msgs/RGBDFrame.

The pose comes from tf (`map_frame` -> the colour image's frame at the image stamp; a frame whose
pose is not in tf yet waits for it up to `tf_timeout`), from a PoseStamped topic, or is ESTIMATED by
frame-to-model RGB-D odometry (clseg_core/sensing/odometry.py: Open3D point-to-plane odometry against a TSDF
of its own) when pose_source is "odometry", or when pose_source is "tf", `odometry_fallback` is on
and tf has given no pose for the camera at all (a recording without poses). Estimated poses are
logged as such, start at the identity (the first frame of each task defines `map_frame`), and a
frame whose alignment fails is dropped ("odometry lost tracking") rather than given a guess. Frames that
cannot be matched, or are malformed (wrong encoding, size mismatch, no intrinsics), are dropped,
counted by reason, logged on a period and acknowledged as dropped on `frame_acks` (so that a
lockstep player goes on).

Subscribed topics
  color/image_raw (sensor_msgs/Image)            rgb8 / bgr8 / bgra8 colour.
  depth/image_raw (sensor_msgs/Image)            REP 118 depth registered to colour (16UC1 mm, 32FC1 m).
  color/camera_info (sensor_msgs/CameraInfo)     intrinsics, matched by stamp like the images.
  /tf, /tf_static (tf2_msgs/TFMessage)           when pose_source = tf.
  pose (geometry_msgs/PoseStamped)               when pose_source = pose_topic (camera-to-map).
  segmentation/probabilities (clseg_msgs/ClassProbabilities)  when with_prediction.
  ground_truth/labels (sensor_msgs/Image, mono8)  when with_ground_truth.
  frame_meta (clseg_msgs/FrameMeta)              when with_frame_meta.
  task_events (clseg_msgs/TaskEvent, latched)    the current task id.
Published topics
  frames (clseg_msgs/RGBDFrame)                  one message per matched frame.
  frames/colour (clseg_msgs/RGBDFrame)           the same without depth and prediction (what the trainer
                                                 reads), published only while someone subscribes.
  frame_acks (clseg_msgs/FrameAck)               dropped frames, acknowledged as dropped.
  odometry/pose (geometry_msgs/PoseStamped)      the estimated camera pose, while odometry is in use.
Parameters: the table in clseg_nodes/params/pose_intake.py (the node declares from it; reference page:
docs/nodes/pose_intake.md)."""
from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

from clseg_core.common.geometry import pose_to_matrix, rigid_error
from clseg_core.common.run_events import RunEvents
from clseg_core.sensing.keyframes import KeyframeSelector
from clseg_core.sensing.sync import FrameSync, TimeJumpDetector
from clseg_core.sensing.tf_buffer import TfBuffer, TfLookupError
from clseg_msgs.msg import ClassProbabilities, FrameAck, FrameMeta, RGBDFrame, TaskEvent
from clseg_nodes.conversions.core import ConversionError, camera_info_K, depth_to_metres, image_to_array, pose_to_T, stamp_ns, T_to_pose
from clseg_nodes.params.pose_intake import PARAMS
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, run, steady_clock
from clseg_nodes.qos import LATCHED, TF_STATIC, pipeline

if TYPE_CHECKING:
    from clseg_core.sensing.odometry import RgbdOdometry



class PoseIntakeNode(Node):
    def __init__(self) -> None:
        super().__init__("pose_intake")
        p = declare_table(self, PARAMS)
        self.pose_source = p["pose_source"]
        self.map_frame = p["map_frame"]
        self.camera_frame = p["camera_frame"]
        self.jump_back_ns = int(p["time_jump_tolerance"] * 1e9)
        tol_ms = p["sync_tolerance_ms"]
        self.tf_timeout_ns = int(p["tf_timeout"] * 1e9)
        self.with_prediction = p["with_prediction"]
        self.with_gt = p["with_ground_truth"]
        self.with_meta = p["with_frame_meta"]
        self.keyframes = KeyframeSelector(p["keyframe_translation"], p["keyframe_rotation"], p["keyframe_interval"])
        self.keyframes_only = p["keyframes_only"]
        period = p["report_period"]
        self.odometry_fallback = p["odometry_fallback"]
        self._odometry_args = {k: p[f"odometry_{k}"] for k in ("voxel_size", "depth_max", "min_fitness",
                                                                "track_scale", "features", "predict_motion")}
        self._odometry_args["fuse_min_step_m"] = p["odometry_fuse_min_step"]
        self.odometry: RgbdOdometry | None = None
        self.tf_poses_found = 0

        others = (["depth", "info"] + (["prediction"] if self.with_prediction else []) + (["gt"] if self.with_gt else [])
                  + (["meta"] if self.with_meta else []))
        if self.pose_source == "pose_topic":
            others.append("pose")
        self.sync = FrameSync("color", others, int(tol_ms * 1e6), on_drop=lambda _s, color, why: self._ack_dropped(color, why))
        if p["tf_cache_time"] <= p["tf_timeout"]:
            raise ValueError(f"tf_cache_time ({p['tf_cache_time']} s) must exceed tf_timeout ({p['tf_timeout']} s): "
                             "a frame waiting for its pose needs the transforms around its stamp")
        self.tf = TfBuffer(cache_ns=int(p["tf_cache_time"] * 1e9))
        self.jumps = TimeJumpDetector(self.jump_back_ns)
        self.time_jumps = 0
        self.stale_messages = 0   # messages of the old timeline that arrived after a jump, dropped
        self.stale_reported = 0
        self.task_id = 0
        self.frame_index = 0
        self.published = 0
        self.waiting_for_tf: deque[tuple[int, dict]] = deque()
        self.waiting_high_water = 0
        self.high_water_reported: tuple = ()
        self.events = RunEvents.from_env(self.get_name())   # facts for tools (clseg_core.common.run_events)
        self.dropped_reported: dict[str, int] = {}
        self.drop_details: dict[str, str] = {}   # reason -> the last dropped frame's detail, for the report

        sensor = QoSProfile(depth=10)
        self.create_subscription(Image, "color/image_raw", lambda m: self._add("color", m), sensor)
        self.create_subscription(Image, "depth/image_raw", lambda m: self._add("depth", m), sensor)
        self.create_subscription(CameraInfo, "color/camera_info", lambda m: self._add("info", m), sensor)
        if self.with_prediction:
            self.create_subscription(ClassProbabilities, "segmentation/probabilities",
                                     lambda m: self._add("prediction", m), pipeline(10))
        if self.with_gt:
            self.create_subscription(Image, "ground_truth/labels", lambda m: self._add("gt", m), sensor)
        if self.with_meta:
            self.create_subscription(FrameMeta, "frame_meta", lambda m: self._add("meta", m), sensor)
        if self.pose_source == "tf":
            self.create_subscription(TFMessage, "/tf", lambda m: self._on_tf(m, False), QoSProfile(depth=100))
            self.create_subscription(TFMessage, "/tf_static", lambda m: self._on_tf(m, True), TF_STATIC)
        else:
            self.create_subscription(PoseStamped, "pose", lambda m: self._add("pose", m), sensor)
        self.create_subscription(TaskEvent, "task_events", self._on_task, LATCHED)
        self.pub = PipelinePublisher(self, RGBDFrame, "frames", pipeline(10))
        # The same frames without depth and prediction, for the trainer (all it reads is the colour image and
        # the ground truth): 230 of 582 kB at 320x240, what crosses to a trainer on another machine.
        self.pub_colour = PipelinePublisher(self, RGBDFrame, "frames/colour", pipeline(10))
        self.pub_odometry = self.create_publisher(PoseStamped, "odometry/pose", QoSProfile(depth=10))
        self.ack_pub = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100))
        self.create_timer(period, self._report, clock=steady_clock())
        source = {"tf": f"tf {self.map_frame} -> camera" + (" (RGB-D odometry if tf has none)" if self.odometry_fallback else ""),
                  "pose_topic": "the pose topic", "odometry": "RGB-D odometry (ESTIMATED)"}[self.pose_source]
        self.get_logger().info(f"synchronising color + {', '.join(others)}; poses from {source}")
        if self.pose_source == "odometry":
            self._start_odometry("pose_source is 'odometry'")

    # --- inputs -------------------------------------------------------------------------
    def _on_task(self, msg: TaskEvent) -> None:
        if msg.event == TaskEvent.EVENT_START and msg.task_id != self.task_id:
            self.task_id = msg.task_id
            self.keyframes.reset()
            if self.odometry is not None:
                self.odometry.reset()  # a new room: its first frame defines the map frame again
            self.get_logger().info(f"task {msg.task_id} ('{msg.task_name}') started")

    def _on_tf(self, msg: TFMessage, static: bool) -> None:
        transforms = [(tr, stamp_ns(tr.header.stamp)) for tr in msg.transforms]
        if not static:
            # per edge: transforms of one edge come from one publisher, in order (edges of different
            # publishers, e.g. a SLAM's map -> odom behind odometry's odom -> base, lag each other).
            # Every jump is seen before anything is added, so that a reset does not drop this message.
            fresh = []
            for tr, stamp in transforms:
                key = f"tf {tr.child_frame_id}"
                if self.jumps.stale(key, stamp):
                    self.stale_messages += 1   # the old timeline's, after a jump: not a pose of the new one
                    continue
                jump = self.jumps.check(key, stamp)
                if jump:
                    self._time_jumped(key, jump)
                fresh.append((tr, stamp))
            transforms = fresh
        for tr, stamp in transforms:
            self.tf.add(tr.header.frame_id, tr.child_frame_id, stamp, self._tf_matrix(tr), static)
        self._retry_tf()

    @staticmethod
    def _tf_matrix(tr) -> np.ndarray:
        t, q = tr.transform.translation, tr.transform.rotation
        return pose_to_matrix(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w]))

    def _add(self, stream: str, msg) -> None:
        stamp = stamp_ns(msg.header.stamp)
        if self.jumps.stale(stream, stamp):
            self.stale_messages += 1   # sent before a jump (e.g. a late prediction), arrived after it
            if stream == "color":
                self._ack_dropped(msg, "sent before a time jump")
            return
        jump = self.jumps.check(stream, stamp)
        if jump:
            self._time_jumped(stream, jump)
        for s, parts in self.sync.add(stream, stamp, msg):
            self._handle(s, parts)

    def _time_jumped(self, stream: str, jump_ns: int) -> None:
        """Stamps went back (a looping bag, a restarted recording, a clock reset): everything waiting
        and every transform over time belongs to the old timeline and would stall the matching."""
        self.get_logger().warning(f"{stream}: time jumped back by {jump_ns / 1e9:.1f} s (bag loop or clock "
                                  "reset): frame sync, tf buffer (static transforms kept), keyframes and odometry reset")
        self.sync.reset()
        self.tf.clear(keep_static=True)
        self.waiting_for_tf.clear()
        self.keyframes.reset()
        if self.odometry is not None:
            self.odometry.reset()
        self.time_jumps += 1

    # --- matching ------------------------------------------------------------------------
    def _handle(self, stamp: int, parts: dict) -> None:
        if self.odometry is not None:
            self._emit_odometry(stamp, parts)
            return
        if self.pose_source == "pose_topic":
            T = pose_to_T(parts["pose"].pose)
            self._emit(stamp, parts, T)
            return
        self.waiting_for_tf.append((stamp, parts))
        self.waiting_high_water = max(self.waiting_high_water, len(self.waiting_for_tf))
        self._retry_tf()

    def _retry_tf(self) -> None:
        """Emit the frames whose pose tf can give; a frame waits while tf has not caught up with
        its stamp, for at most tf_timeout (measured in frame time, so it works under sim time)."""
        while self.waiting_for_tf:
            stamp, parts = self.waiting_for_tf[0]
            frame = self.camera_frame or parts["color"].header.frame_id
            try:
                T = self.tf.lookup(self.map_frame, frame, stamp, tolerance_ns=0)
            except TfLookupError as exc:
                newest_frame = self.waiting_for_tf[-1][0]
                if self.tf.newest_stamp() < stamp and newest_frame - stamp < self.tf_timeout_ns:
                    return  # its pose may still arrive
                if self.odometry_fallback and self.tf_poses_found == 0:
                    self._start_odometry(f"tf has no camera pose ({exc})")
                    while self.waiting_for_tf:
                        self._emit_odometry(*self.waiting_for_tf.popleft())
                    return
                self.waiting_for_tf.popleft()
                self._drop(parts["color"], "no pose in tf", str(exc))
                continue
            self.waiting_for_tf.popleft()
            self.tf_poses_found += 1
            self._emit(stamp, parts, T)

    # --- odometry ------------------------------------------------------------------------
    def _start_odometry(self, why: str) -> None:
        from clseg_core.sensing.odometry import RgbdOdometry  # Open3D: imported only when needed (start-up time)
        self.odometry = RgbdOdometry(**self._odometry_args)
        self.get_logger().warning(f"{why}: camera poses are ESTIMATED by RGB-D odometry from here on "
                                  f"(frame to model, {self._odometry_args['voxel_size'] * 100:.0f} cm model); "
                                  f"the first frame of each task defines '{self.map_frame}'")

    def _emit_odometry(self, stamp: int, parts: dict) -> None:
        assert self.odometry is not None        # called only once odometry has started
        color, depth = parts["color"], parts["depth"]
        try:
            K = camera_info_K(parts["info"])
            rgb = image_to_array(color) if self.odometry.features else None  # only the features read it
            if rgb is not None and (rgb.ndim != 3 or rgb.shape[:2] != (depth.height, depth.width)):
                rgb = None
            result = self.odometry.track(depth_to_metres(image_to_array(depth), depth.encoding), K, rgb)
        except (ConversionError, ValueError) as exc:
            self._drop(color, "odometry cannot use this frame", str(exc))
            return
        if not result.tracked:
            self._drop(color, "odometry lost tracking")
            self.get_logger().warning(f"odometry lost tracking at {stamp / 1e9:.3f} s (fitness {result.fitness:.2f}); "
                                      "the frame is dropped", throttle_duration_sec=5.0)
            return
        self.pub_odometry.publish(PoseStamped(header=Header(stamp=color.header.stamp, frame_id=self.map_frame),
                                              pose=T_to_pose(result.T_map_camera)))
        self._emit(stamp, parts, result.T_map_camera)

    def _emit(self, stamp: int, parts: dict, T: np.ndarray) -> None:
        color, depth = parts["color"], parts["depth"]
        info = parts["info"]
        problem = self._check(color, depth, info, parts.get("prediction"))
        if problem:
            self._drop(color, problem)
            return
        err = rigid_error(T)
        if err:
            self._drop(color, "camera pose is not rigid", err)
            return
        key = self.keyframes(stamp, T)
        if self.keyframes_only and not key:
            self._drop(color, "not a keyframe")
            return
        task_id = parts["meta"].task_id if "meta" in parts else self.task_id
        msg = RGBDFrame(header=color.header, frame_index=self.frame_index, task_id=task_id, is_keyframe=key,
                        color=color, depth=depth, camera_info=info, camera_to_map=T_to_pose(T))
        msg.header.frame_id = self.map_frame
        if "prediction" in parts:
            msg.prediction = parts["prediction"]
        if "gt" in parts:
            msg.ground_truth = parts["gt"]
        self.frame_index += 1
        self.published += 1
        self.pub.publish(msg)
        if self.count_subscribers(self.pub_colour.topic_name):
            msg.depth, msg.prediction = Image(), ClassProbabilities()
            self.pub_colour.publish(msg)

    def _check(self, color: Image, depth: Image, info: CameraInfo, pred: ClassProbabilities | None) -> str | None:
        try:
            camera_info_K(info)
        except ValueError as exc:
            return str(exc)
        if color.encoding not in ("rgb8", "bgr8", "bgra8", "rgba8"):
            return f"colour encoding '{color.encoding}' is not rgb8/bgr8/bgra8/rgba8"
        if depth.encoding not in ("16UC1", "32FC1", "mono16"):
            return f"depth encoding '{depth.encoding}' is not REP 118 (16UC1 mm or 32FC1 m)"
        if (depth.height, depth.width) != (color.height, color.width):
            return (f"depth {depth.width}x{depth.height} is not registered to colour {color.width}x{color.height} "
                    "(use the driver's aligned / registered depth)")
        if pred is not None and not (0 < pred.height <= color.height and 0 < pred.width <= color.width):
            return (f"prediction {pred.width}x{pred.height} does not fit colour {color.width}x{color.height} "
                    "(it must be the colour size or a coarser grid over it)")
        return None

    def _drop(self, color: Image, reason: str, detail: str = "") -> None:
        """Count a dropped frame by `reason` (a fixed text: the counts' keys, so they stay few however long
        the node runs) and acknowledge it with the frame's own `detail` (stamps, gaps, errors)."""
        self.sync.dropped[reason] += 1
        if detail:
            self.drop_details[reason] = detail
        self._ack_dropped(color, f"{reason} ({detail})" if detail else reason)

    def _ack_dropped(self, color: Image, reason: str) -> None:
        """Acknowledge a dropped frame, so that a lockstep player does not wait for it."""
        self.ack_pub.publish(FrameAck(header=color.header, frame_index=self.frame_index,
                                      node_name=self.get_fully_qualified_name(), dropped=True, reason=reason))

    def _report(self) -> None:
        new = {r: n - self.dropped_reported.get(r, 0) for r, n in self.sync.dropped.items()
               if n > self.dropped_reported.get(r, 0)}
        if new:
            self.get_logger().warning(f"{self.published} frames published; dropped since last report: "
                                      + ", ".join(f"{n} ({r}; last: {self.drop_details[r]})" if r in self.drop_details
                                                  else f"{n} ({r})" for r, n in sorted(new.items())))
            self.dropped_reported = dict(self.sync.dropped)
        if self.stale_messages > self.stale_reported:
            self.get_logger().info(f"{self.stale_messages - self.stale_reported} messages sent before a time jump "
                                   "and received after it dropped (the old timeline's)")
            self.stale_reported = self.stale_messages
        high_water = (tuple(sorted(self.sync.high_water.items())), self.waiting_high_water)
        if high_water != self.high_water_reported and high_water[0]:
            # logged when it rises: the memory the node holds at its worst (it keeps that peak mapped)
            self.get_logger().info("frame sync's high-water mark (messages held at once, at most "
                                   f"{self.sync.max_pending} a stream): " + ", ".join(f"{s} {n}" for s, n in high_water[0])
                                   + f"; frames waiting for tf: {self.waiting_high_water}")
            self.events.emit("sync_high_water", messages=dict(high_water[0]), waiting_for_tf=self.waiting_high_water)
            self.high_water_reported = high_water
        if self.odometry is not None and self.odometry.frames:
            self.get_logger().info(f"odometry (ESTIMATED poses): {self.odometry.frames} frames of this task, "
                                   f"{self.odometry.lost} lost")


def main(args: list[str] | None = None) -> int:
    return run(PoseIntakeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
