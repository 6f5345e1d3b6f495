"""pseudo_labels: ray-casts the semantic map from each frame's camera pose and publishes the
result as `/pseudo_labels` (thesis 4.4: label, re-projected confidence, top-3), each pixel read at
the frame's measured point where it has a label (`label_at_measured_depth`).

The node keeps a replica of the map fed only by the mapper's block updates, so it can run in
another process or on another machine. Pixels whose confidence is below th_repro, or whose ray hits
nothing, are unlabeled (0). Modes:
  online     each frame against the map as it is right after that frame was integrated;
  hindsight  at the end of a task, every keyframe of the task against the final map (the thesis'
             choice: the map is better in hindsight);
  both       both of the above (PseudoLabel.mode tells them apart).
The hindsight pass runs in a worker process on a copy of the final map (`hindsight_worker`;
clseg_core/mapping/hindsight.py says why), so the online labels go on meanwhile.

Subscribed topics
  frames (clseg_msgs/RGBDFrame)                  the frames (poses, intrinsics) to label.
  map_updates (clseg_msgs/MapBlockUpdate)        the mapper's block updates (one per frame).
  frame_acks (clseg_msgs/FrameAck)               frames the mapper rejected (dropped) are not labelled.
  task_events (clseg_msgs/TaskEvent, latched)    a task's end triggers the hindsight pass.
Published topics
  pseudo_labels (clseg_msgs/PseudoLabel)         one per labelled frame (and mode); online labels also
                                                 carry how well the ray-cast depth matches the frame's
                                                 measured depth (a label-free quality figure).
  pseudo_labels/hindsight (clseg_msgs/PseudoLabel)  the hindsight labels alone, compact, for the trainer:
                                                 top-3 only (label, confidence, segment_confidence empty;
                                                 0.69 of 1.38 MB at 320x240), published only while someone
                                                 subscribes.
  frame_acks (clseg_msgs/FrameAck)               every frame once it is done here (lockstep replay).
Parameters: the table in clseg_nodes/params/pseudo_labels.py (the node declares from it; reference page:
docs/nodes/pseudo_labels.md)."""
from __future__ import annotations

import time
from collections import deque
from concurrent.futures import BrokenExecutor
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from clseg_core.common.run_events import RunEvents
from clseg_core.mapping import refine_2d
from clseg_core.mapping.hindsight import (HindsightJob, HindsightLabel, HindsightPass, HindsightView, HindsightWorker,
                                          RunningPass, depth_from_mm, depth_to_mm)
from clseg_core.mapping.label_quality import depth_agreement
from clseg_core.mapping.segments import RefineConfig
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label
from clseg_msgs.msg import FrameAck, MapBlockUpdate, PseudoLabel, RGBDFrame, TaskEvent
from clseg_nodes.conversions.core import (ConversionError, array_to_image, camera_info_K, depth_to_metres,
                                          image_to_array, pose_to_T, probabilities_to_msg, stamp_ns)
from clseg_nodes.conversions.map import export_from_msg
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, run
from clseg_nodes.params.semantic_map import map_kwargs
from clseg_nodes.params.pseudo_labels import PARAMS
from clseg_nodes.qos import LATCHED, UPDATES_READER_QOS, pipeline

MAX_PENDING = 60  # frames waiting for their map update (2 s at 30 Hz; each holds its depth image)
# How long an ack of a dropped frame or a map update that came before its frame is remembered for that
# frame. Stamps repeat when a bag loops (the sample's every 13.3 s): pose intake acks every frame that is
# not a keyframe as dropped, and with no limit such an ack dropped the keyframe of the same stamp one
# loop later, silently (two thirds of bench live's online labels).
STAMP_MEMORY_S = 10.0


@dataclass
class View:
    """What is needed to label a frame later: its header, pose, intrinsics and size."""

    header: Header
    frame_index: int
    task_id: int
    K: np.ndarray
    T: np.ndarray
    width: int
    height: int
    keyframe: bool
    depth_mm: np.ndarray | None = None  # measured depth, uint16 mm (0 = none), while a label still needs it
    color: np.ndarray | None = None  # the colour image, kept only for a 2D refinement (refine_2d)

    def depth_m(self) -> np.ndarray | None:
        return depth_from_mm(self.depth_mm)


@dataclass
class _Pass:
    """A hindsight pass in the worker and how far its labels are published."""

    run: RunningPass
    views: list[View]
    worker: HindsightWorker
    t0: float
    published: int = 0
    label_seconds: float = 0.0


class PseudoLabelNode(Node):
    def __init__(self) -> None:
        super().__init__("pseudo_labels")
        self.events = RunEvents.from_env(self.get_name())   # facts for tools (clseg_core.common.run_events)
        p = declare_table(self, PARAMS)
        self.mode, self.th_repro, self.refine, self.refine_2d = p["mode"], p["th_repro"], p["refine"], p["refine_2d"]
        self.refine_2d_online = p["refine_2d_online"]
        self.at_measured_depth = p["label_at_measured_depth"]
        self.online_raycast = p["online_raycast"]
        if not self.online_raycast and not self.at_measured_depth:
            raise ValueError("online_raycast false reads the online labels at the measured points only: it needs "
                             "label_at_measured_depth true")
        self.refine_config = RefineConfig(segment_weight=p["segment_weight"], prior_strength=p["prior_strength"],
                                          prior_floor=p["prior_floor"], prior_ceiling=p["prior_ceiling"],
                                          prior_wall=p["prior_wall"], up=tuple(p["up_axis"]))
        if "crf" in self.refine_2d.split("+") and not refine_2d.crf_available():
            raise ValueError("refine_2d 'crf' needs pydensecrf2 (in requirements.lock; `./clseg` installs it)")
        if self.refine_2d and self.mode == "online" and not self.refine_2d_online:
            self.get_logger().warning(f"refine_2d '{self.refine_2d}' does nothing here: it refines hindsight labels and "
                                      "mode is 'online'; set refine_2d_online to refine the online labels")
        self._previous: dict = {}  # refine_2d.apply's memory of the last online label (flow's partner)
        # Hindsight passes run in a worker process (clseg_core/mapping/hindsight.py says why); their
        # results are published here, in the executor's thread, in the order the tasks ended.
        self.hindsight_nice = p["hindsight_nice"]
        self.worker = HindsightWorker(self.hindsight_nice) if p["hindsight_worker"] and self.mode != "online" else None
        self.running: deque[_Pass] = deque()
        self._results_ready = self.create_guard_condition(self._publish_finished)
        self.closing = False
        self.map = SemanticMap(**map_kwargs(p))
        self.task_id = 0
        self.pending: dict[int, View] = {}      # frames waiting for their map update
        self.integrated: dict[int, float] = {}   # stamps whose update arrived before the frame: when
        self.dropped: dict[int, float] = {}
        self.unmatched = 0
        self.keyframes: dict[int, list[View]] = {}
        self.done_hindsight: set[int] = set()
        self.count = 0
        self.pub = PipelinePublisher(self, PseudoLabel, "pseudo_labels", pipeline(20))
        # The hindsight labels alone, for the trainer: on another machine it would otherwise receive
        # every online label too (one per frame, 1.2 MB at 320x240) only to drop it.
        self.pub_hindsight = PipelinePublisher(self, PseudoLabel, "pseudo_labels/hindsight", pipeline(20))
        self.pub_ack = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100))
        self.create_subscription(RGBDFrame, "frames", self._on_frame, pipeline(50))
        self.create_subscription(MapBlockUpdate, "map_updates", self._on_update, UPDATES_READER_QOS)
        self.create_subscription(FrameAck, "frame_acks", self._on_ack, pipeline(100))
        self.create_subscription(TaskEvent, "task_events", self._on_task, LATCHED)
        self.get_logger().info(f"pseudo labels ({self.mode}), th_repro {self.th_repro}, replica of "
                               f"{self.map.voxel_size * 100:.0f} cm map")

    # --- inputs ----------------------------------------------------------------------------
    def _on_frame(self, msg: RGBDFrame) -> None:
        s = stamp_ns(msg.header.stamp)
        view = View(header=msg.color.header, frame_index=msg.frame_index, task_id=msg.task_id,
                    K=camera_info_K(msg.camera_info), T=pose_to_T(msg.camera_to_map), width=msg.color.width,
                    height=msg.color.height, keyframe=msg.is_keyframe,
                    depth_mm=self._measured_depth(msg) if self._keeps_depth(msg) else None,
                    color=np.ascontiguousarray(image_to_array(msg.color)[..., :3]) if self._keeps_color(msg) else None)
        if self._remembered(self.dropped, s):
            return
        if self._remembered(self.integrated, s):
            self._frame_ready(view)
        else:
            self.pending[s] = view
            self._bound_waiting()

    @staticmethod
    def _remembered(stamps: dict[int, float], s: int) -> bool:
        """Whether stamp s was noted (and not longer than STAMP_MEMORY_S ago); the note goes either way."""
        t = stamps.pop(s, None)
        return t is not None and time.monotonic() - t <= STAMP_MEMORY_S

    def _for_hindsight(self, keyframe: bool) -> bool:
        """The frame waits for the task's hindsight pass (keyframes only)."""
        return keyframe and self.mode in ("hindsight", "both")

    def _keeps_depth(self, msg: RGBDFrame) -> bool:
        """The depth is kept for the online label's depth check and, with label_at_measured_depth, for
        the labels' lookup (a keyframe's until its hindsight label)."""
        return self.mode in ("online", "both") or (self.at_measured_depth and self._for_hindsight(msg.is_keyframe))

    def _keeps_color(self, msg: RGBDFrame) -> bool:
        """The colour image is kept only where a 2D refinement will need it."""
        if not self.refine_2d:
            return False
        return (self.refine_2d_online and self.mode in ("online", "both")) or self._for_hindsight(msg.is_keyframe)

    def _bound_waiting(self) -> None:
        """Frames whose map update never comes (the mapper did not keep up and its queue dropped
        them: live use, not lockstep) must not pile up: the oldest go, with a warning."""
        evicted = 0
        while len(self.pending) > MAX_PENDING:
            self.pending.pop(next(iter(self.pending)))
            evicted += 1
        if evicted:
            self.unmatched += evicted
            self.get_logger().warning(f"{self.unmatched} frames so far got no map update (the mapper did not keep up) "
                                      "and no pseudo label", throttle_duration_sec=10.0)
        for stamps in (self.integrated, self.dropped):
            while len(stamps) > MAX_PENDING * 10:
                stamps.pop(next(iter(stamps)))
    @staticmethod
    def _measured_depth(msg: RGBDFrame) -> np.ndarray | None:
        """The frame's depth in millimetres (uint16, 0 = none: exact for 16UC1, the usual encoding)
        for the label-free depth check and the measured-depth lookup; None when it cannot be read
        (the mapper rejects such a frame and says why)."""
        try:
            d = depth_to_metres(image_to_array(msg.depth), msg.depth.encoding)
        except Exception:  # noqa: BLE001 - the mapper reports the bad frame
            return None
        if d.shape != (msg.color.height, msg.color.width):
            return None
        return depth_to_mm(d)

    def _on_ack(self, msg: FrameAck) -> None:
        if not msg.dropped or msg.node_name == self.get_fully_qualified_name():
            return
        s = stamp_ns(msg.header.stamp)
        if self.pending.pop(s, None) is None:
            self.dropped[s] = time.monotonic()  # the frame itself may still come
        self.integrated.pop(s, None)

    def _on_update(self, msg: MapBlockUpdate) -> None:
        if msg.is_snapshot:
            if msg.task_id != self.task_id:
                self._hindsight(self.task_id)  # the old task's map is about to go
                self.task_id = msg.task_id
            self.map.reset()
        try:
            export = export_from_msg(msg)
        except ConversionError as exc:
            self.get_logger().error(f"{exc}: not applied; the replica lacks those blocks until the mapper touches "
                                    "them again")
            return
        self.map.apply_blocks(export)
        if msg.is_snapshot:
            # A snapshot (reset / loaded map) is stamped with the mapper's clock, which under sim time
            # can equal the stamp of the task's first frame: it must not stand in for that frame's update.
            return
        s = stamp_ns(msg.header.stamp)
        view = self.pending.pop(s, None)
        if view is not None:
            self._frame_ready(view)
        else:
            self.integrated[s] = time.monotonic()

    def _on_task(self, msg: TaskEvent) -> None:
        if msg.event == TaskEvent.EVENT_END:
            self._hindsight(msg.task_id)

    # --- labelling -------------------------------------------------------------------------
    def _frame_ready(self, view: View) -> None:
        """The frame is in the replica: label it online and/or keep it for hindsight, then ack."""
        if self.mode in ("online", "both"):
            self._label_online(view)
        hindsight = self._for_hindsight(view.keyframe)
        if not (hindsight and self.at_measured_depth):
            view.depth_mm = None
        if hindsight:
            self.keyframes.setdefault(view.task_id, []).append(view)
        self.pub_ack.publish(FrameAck(header=view.header, frame_index=view.frame_index,
                                      node_name=self.get_fully_qualified_name()))

    def _hindsight(self, task_id: int) -> None:
        views = self.keyframes.pop(task_id, [])
        if self.mode == "online" or task_id in self.done_hindsight or not views:
            return
        self.done_hindsight.add(task_id)
        job = HindsightJob.of(task_id, self.map, [HindsightView(v.K, v.T, v.width, v.height, v.depth_mm, v.color)
                                                  for v in views],
                              refine=self.refine, refine_config=self.refine_config, refine_2d_spec=self.refine_2d)
        for v in views:
            v.color = v.depth_mm = None   # the job has them now
        if self.worker is None:
            t0, label_seconds = time.perf_counter(), 0.0
            hp = HindsightPass(job)
            for i, (view, hview) in enumerate(zip(views, job.views)):
                label = hp.label(hview)
                self._publish_hindsight(view, label, hp.map.version, i, len(views))
                label_seconds += label.seconds
            self._hindsight_done(task_id, views, hp.map.version, hp.detail, time.perf_counter() - t0,
                                 "in the node's thread", label_seconds)
            return
        running = self.worker.submit(job)
        for future in [running.started, *running.labels]:
            future.add_done_callback(lambda _: self._wake())
        self.running.append(_Pass(running, views, self.worker, time.perf_counter()))
        self.get_logger().info(f"task {task_id}: hindsight pass of {len(views)} keyframes handed to the worker "
                               f"(map version {self.map.version})")

    def _wake(self) -> None:
        """A worker Future is done (called in the pool's thread): run _publish_finished in the node's.
        Not once the node is closing: stopping the worker fails the Futures still queued, after the
        guard condition may be gone."""
        if not self.closing:
            self._results_ready.trigger()

    def _publish_finished(self) -> None:
        """Publish what the worker has finished, in order: a task's labels as they come, a later task's
        after an earlier one's."""
        while self.running:
            p = self.running[0]
            if not p.run.started.done():
                return
            try:
                version, detail = p.run.started.result()
                while p.published < len(p.views) and p.run.labels[p.published].done():
                    label = p.run.labels[p.published].result()
                    self._publish_hindsight(p.views[p.published], label, version, p.published, len(p.views))
                    p.published += 1
                    p.label_seconds += label.seconds
                if p.published < len(p.views):
                    return
            except Exception as exc:  # noqa: BLE001 - one task's labels are lost, the node goes on
                died = isinstance(exc, BrokenExecutor)
                why = "the worker process died" if died else f"{type(exc).__name__}: {exc}"
                self.get_logger().error(f"task {p.run.task_id}: hindsight pass failed after {p.published} of "
                                        f"{len(p.views)} labels ({why}); the rest of its labels will not come")
                for f in p.run.labels:
                    f.cancel()
                self.running.popleft()
                if died and p.worker is self.worker:
                    p.worker.close()
                    self.worker = HindsightWorker(self.hindsight_nice)
                    self.get_logger().warning("started a new hindsight worker for the next tasks")
                continue
            self.running.popleft()
            self._hindsight_done(p.run.task_id, p.views, version, detail, time.perf_counter() - p.t0,
                                 "in the worker", p.label_seconds)

    def _hindsight_done(self, task_id: int, views: list[View], version: int, detail: str, seconds: float,
                        where: str, label_seconds: float) -> None:
        parts = [detail] if detail else []
        if self.refine_2d:
            parts.append(f"2D refinement '{self.refine_2d}', ray cast included: "
                         f"{label_seconds * 1e3 / len(views):.0f} ms a label")
        self.get_logger().info(f"task {task_id}: {len(views)} hindsight pseudo labels from the final map "
                               f"(version {version}), {seconds:.1f} s {where}" + "".join(f"; {x}" for x in parts))
        self.events.emit("hindsight_done", task=int(task_id), labels=len(views))

    def _publish_hindsight(self, view: View, label: HindsightLabel, map_version: int, index: int,
                           count: int) -> None:
        """The task's `index`-th of `count` hindsight labels."""
        self._publish(view, PseudoLabel.MODE_HINDSIGHT, label.ids, label.probs, label.raycast_ms,
                      map_version=map_version, segment_conf=label.segment_conf, task_label_count=count)
        # progress of the task's pass as run events, every tenth of its labels (a tool's progress bar)
        done = index + 1
        if 10 * done // max(count, 1) > 10 * index // max(count, 1):
            self.events.emit("hindsight_progress", task=int(view.task_id), labels=done, of=int(count))

    def _label_online(self, view: View) -> None:
        depth = view.depth_m()
        cast = self.online_raycast or depth is None
        res, ids, probs = view_label(self.map, view.K, view.T, view.width, view.height, color=view.color,
                                     refine_2d_spec=self.refine_2d if self.refine_2d_online else "",
                                     memory=self._previous, depth=depth if self.at_measured_depth else None,
                                     cast=cast)
        check = depth_agreement(res.depth, depth) if depth is not None and cast else (float("nan"), float("nan"))
        self._publish(view, PseudoLabel.MODE_ONLINE, ids, probs, res.raycast_ms + res.lookup_ms,
                      map_version=self.map.version, depth_check=check)

    def _publish(self, view: View, mode: int, ids: np.ndarray, probs: np.ndarray, raycast_ms: float, *,
                 map_version: int, segment_conf: np.ndarray | None = None, task_label_count: int = 0,
                 depth_check: tuple[float, float] = (float("nan"), float("nan"))) -> None:
        """One PseudoLabel (and its compact copy on pseudo_labels/hindsight) from a label's top-k."""
        keep = probs[0] >= self.th_repro if self.th_repro > 0 else np.ones(ids.shape[1:], bool)
        keep &= ids[0] > 0
        labels = np.where(keep, ids[0], 0).astype(np.uint8)
        conf = np.where(keep, probs[0], 0).astype(np.float32)
        ids = np.where(keep[None], ids, 0).astype(np.uint8)
        probs = np.where(keep[None], probs, 0).astype(np.float32)
        msg = PseudoLabel(header=view.header, frame_index=view.frame_index, task_id=view.task_id,
                          map_version=map_version, mode=mode, task_label_count=task_label_count,
                          labelled_ratio=float(keep.mean()),
                          th_repro=float(self.th_repro), raycast_ms=float(raycast_ms))
        msg.depth_error_median, msg.depth_inlier_ratio = depth_check
        msg.label = array_to_image(labels, "mono8", view.header)
        msg.confidence = array_to_image(conf, "32FC1", view.header)
        msg.top_k = probabilities_to_msg(ids, probs, NUM_CLASSES, view.header)
        if segment_conf is not None:
            msg.segment_confidence = array_to_image(np.where(keep, segment_conf, 0).astype(np.float32), "32FC1",
                                                    view.header)
        self.pub.publish(msg)
        if mode == PseudoLabel.MODE_HINDSIGHT and self.count_subscribers(self.pub_hindsight.topic_name):
            msg.label, msg.confidence, msg.segment_confidence = Image(), Image(), Image()  # the top-3 carries them
            self.pub_hindsight.publish(msg)
        self.count += 1

    def destroy_node(self) -> None:
        self.closing = True
        if self.worker is not None:
            if self.running:
                self.get_logger().warning(f"shutting down with {len(self.running)} hindsight passes unfinished: "
                                          "their labels are not published")
            self.worker.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(PseudoLabelNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
