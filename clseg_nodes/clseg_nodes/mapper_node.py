"""mapper: the semantic voxel map (thesis 4.4, Kimera-Semantics style) — Open3D TSDF plus a class
distribution per voxel, fused frame by frame by Bayesian filtering in log space.

Each RGBDFrame's depth is integrated; every r_sub-th pixel whose network confidence is at least
th_net updates the class distribution of the voxels around its surface point, with Kimera's
measurement model (one-hot label, fixed probability p_meas) or the confidence-weighted one (the
network's top-k probabilities tempered by confidence_weight). Bad frames (no valid depth, sizes
that do not match, a non-rigid pose, a pose jump) are rejected with a log line, acknowledged as
dropped, and leave the map untouched. A new task (TaskEvent start) resets the map.

Subscribed topics
  frames (clseg_msgs/RGBDFrame)                 synchronised frames from pose_intake.
  task_events (clseg_msgs/TaskEvent, latched)   a start event of a new task resets the map (so does the
                                                first frame of a new task: RGBDFrame.task_id); frames of
                                                the task before within 2 s of the event are dropped.
Published topics
  map_updates (clseg_msgs/MapBlockUpdate, reliable)  the blocks each frame touched, for replicas
                                                     (one update per received frame).
  semantic_map/cloud (sensor_msgs/PointCloud2)  labelled voxel centres (x, y, z, rgb, label), every
                                                viz_period while somebody subscribes.
  /diagnostics (diagnostic_msgs/DiagnosticArray) timing, block / voxel counts, memory: every
                                                report_period and at the end of each task.
  frame_acks (clseg_msgs/FrameAck)              rejected frames, acknowledged as dropped.
Services
  ~/save_map (clseg_msgs/SaveMap)    PLY mesh coloured by label + reloadable .npz map.
  ~/load_map (clseg_msgs/LoadMap)    replace the map by a saved one (published as a snapshot).
  ~/reset_map (clseg_msgs/ResetMap)  clear the map.
Parameters (read-only unless noted)
  voxel_size (double, 0.05 m), block_resolution (int, 8: with 16 the ray cast skips over thin surfaces), block_count (int, 4000, initial capacity),
  truncation (double, 4.0 voxels), depth_min (double, 0.1 m), depth_max (double, 5.0 m),
  r_sub (int, 0 = eq. 4.4: d_voxel * f_x / Z_obj), th_net (double, 0.0), measurement_model (string,
  "kimera" or "confidence"), p_meas (double, 0.8), confidence_weight (double, 1.0),
  label_band (int, 1 voxel each side of the surface), max_translation (double, 0.5 m) and
  max_rotation (double, 30 deg) between consecutive frames, relocalise_after (int, 5: a pose jump
  confirmed by this many consecutive, mutually consistent frames is accepted as a relocalisation;
  0 = never), use_ground_truth (bool, false: fuse the
  frame's ground-truth labels instead of the prediction — the pipeline check),
  save_dir (string, "maps"), viz_period (double, 2.0 s), report_period (double, 10.0 s),
  autosave_period (double, 0.0 s = off): every period (when the map changed) and at each task's end,
  the map is written to save_dir/autosave.npz (+ autosave.json: task, version), atomically, so a
  crash leaves the previous copy whole; resume (bool, false): at start, load that autosave (a
  respawned mapper goes on with the map it had, see the launcher's `respawn`).
A new subscriber to map_updates (a restarted pseudo-label node) gets a snapshot of the whole map.
"""
from __future__ import annotations

import array
import json
from collections import deque
import os
import time
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from clseg_core.frames import SensorFrame
from clseg_core.nyu40 import PALETTE
from clseg_core.semantic_map import FrameRejected, SemanticMap
from clseg_msgs.msg import FrameAck, MapBlockUpdate, RGBDFrame, TaskEvent
from clseg_msgs.srv import LoadMap, ResetMap, SaveMap
from clseg_nodes.conversions import ConversionError, camera_info_K, image_to_array, msg_to_probabilities, pose_to_T
from clseg_nodes.node_runtime import PipelinePublisher, declare, run
from clseg_nodes.qos import LATCHED, pipeline

# map_updates. The writer's history: transient local keeps all of it for late joiners, where volatile frees
# what every reader acknowledged (measured, a 4-minute soak: depth 200 held 1.1 GB more in the mapper), so
# the last 20 (a few MB each): enough for a replica whose DDS match completes after the first updates.
# The reader's queue is deep (200) for a replica busy ray casting; a replica that joins late gets a snapshot.
UPDATES_QOS = pipeline(20)
UPDATES_READER_QOS = pipeline(200)


def frame_from_msg(msg: RGBDFrame) -> SensorFrame:
    """The ROS-free frame of an RGBDFrame message (raises ConversionError for malformed ones)."""
    color = image_to_array(msg.color)
    depth = image_to_array(msg.depth)
    if color.ndim != 3 or depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32):
        raise ConversionError(f"colour '{msg.color.encoding}' / depth '{msg.depth.encoding}' encodings are not "
                              "rgb8-like / 16UC1 or 32FC1")
    labels = image_to_array(msg.ground_truth) if msg.ground_truth.height else None
    return SensorFrame(stamp_ns=msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, color=color, depth=depth,
                       K=camera_info_K(msg.camera_info), T_map_camera=pose_to_T(msg.camera_to_map), labels=labels)


def update_msg(export: dict, header: Header, task_id: int, snapshot: bool) -> MapBlockUpdate:
    """A MapBlockUpdate from SemanticMap.export_blocks()."""
    msg = MapBlockUpdate(header=header, map_version=int(export["version"]), task_id=task_id, is_snapshot=snapshot,
                         voxel_size=float(export["voxel_size"]), block_resolution=int(export["block_resolution"]),
                         num_classes=int(export["num_classes"]))
    msg.block_keys = array.array("i", np.ascontiguousarray(export["block_keys"], np.int32).tobytes())
    msg.tsdf = array.array("f", np.ascontiguousarray(export["tsdf"], np.float32).tobytes())
    msg.weight = array.array("f", np.ascontiguousarray(export["weight"], np.float32).tobytes())
    msg.label_voxels = array.array("I", np.ascontiguousarray(export["label_voxels"], np.uint32).tobytes())
    msg.class_log_probs = array.array("f", np.ascontiguousarray(export["label_logp"], np.float32).tobytes())
    return msg


def touched_export(smap: SemanticMap, keys: np.ndarray) -> dict:
    """export_blocks() of `keys`, also when there are none (a rejected frame)."""
    if len(keys):
        return smap.export_blocks(keys)
    r = smap.block_resolution
    return {"block_keys": np.zeros((0, 3), np.int32), "tsdf": np.zeros((0, r, r, r), np.float32),
            "weight": np.zeros((0, r, r, r), np.float32), "label_voxels": np.zeros(0, np.int64),
            "label_logp": np.zeros((0, smap.num_classes), np.float32), "version": np.array(smap.version),
            "voxel_size": np.array(smap.voxel_size), "block_resolution": np.array(r),
            "num_classes": np.array(smap.num_classes)}


def export_from_msg(msg: MapBlockUpdate) -> dict:
    """SemanticMap.apply_blocks() input from a MapBlockUpdate."""
    r = msg.block_resolution
    n = len(msg.block_keys) // 3
    return {"block_keys": np.frombuffer(msg.block_keys, np.int32).reshape(n, 3),
            "tsdf": np.frombuffer(msg.tsdf, np.float32).reshape(n, r, r, r),
            "weight": np.frombuffer(msg.weight, np.float32).reshape(n, r, r, r),
            "label_voxels": np.frombuffer(msg.label_voxels, np.uint32).astype(np.int64),
            "label_logp": np.frombuffer(msg.class_log_probs, np.float32).reshape(-1, msg.num_classes),
            "version": np.array(msg.map_version), "voxel_size": np.array(msg.voxel_size),
            "block_resolution": np.array(r), "num_classes": np.array(msg.num_classes)}


def map_from_params(node: Node) -> SemanticMap:
    """Declare the map parameters on `node` and build the map (shared by mapper and pseudo_labels)."""
    ro = {"read_only": True}
    r_sub = declare(node, "r_sub", 0, "Pixel subsampling (0 = eq. 4.4)", int_range=(0, 64), **ro)
    return SemanticMap(
        voxel_size=declare(node, "voxel_size", 0.05, "Voxel edge [m]", float_range=(0.005, 1.0), **ro),
        block_resolution=declare(node, "block_resolution", 8, "Voxels per block edge", int_range=(4, 32), **ro),
        block_count=declare(node, "block_count", 4000, "Initial block capacity", int_range=(16, 10**7), **ro),
        truncation=declare(node, "truncation", 4.0, "TSDF truncation [voxels]", float_range=(1.0, 20.0), **ro),
        depth_min=declare(node, "depth_min", 0.1, "Minimum depth [m]", float_range=(0.0, 10.0), **ro),
        depth_max=declare(node, "depth_max", 5.0, "Maximum depth [m]", float_range=(0.1, 50.0), **ro),
        r_sub=r_sub or None,
        th_net=declare(node, "th_net", 0.0, "Minimum network confidence to fuse a pixel", float_range=(0.0, 1.0), **ro),
        measurement_model=declare(node, "measurement_model", "kimera", "'kimera' or 'confidence'", **ro),
        p_meas=declare(node, "p_meas", 0.8, "Kimera measurement probability", float_range=(0.03, 0.999), **ro),
        confidence_weight=declare(node, "confidence_weight", 1.0, "Tempering of the network confidence",
                                  float_range=(0.0, 10.0), **ro),
        label_band=declare(node, "label_band", 1, "Voxels updated each side of the surface", int_range=(0, 5), **ro),
        max_translation=declare(node, "max_translation", 0.5, "Pose jump limit [m]", float_range=(0.0, 100.0), **ro),
        max_rotation_deg=declare(node, "max_rotation", 30.0, "Pose jump limit [deg]", float_range=(0.0, 360.0), **ro),
        relocalise_after=declare(node, "relocalise_after", 5, "Consistent frames that accept a pose jump (0 = never)",
                                 int_range=(0, 1000), **ro))


# Seconds after a task's start event in which frames of the task before count as in flight (dropped, not
# a switch back): a frame overtaken by the event arrives within a pipeline latency; a recording whose frame
# task ids disagree with its events keeps sending them, and after this window they switch the map as before.
STALE_WINDOW_S = 2.0


class MapperNode(Node):
    def __init__(self) -> None:
        super().__init__("mapper")
        self.map = map_from_params(self)
        self.use_gt = declare(self, "use_ground_truth", False, "Fuse ground-truth labels (pipeline check)", read_only=True)
        self.save_dir = Path(declare(self, "save_dir", "maps", "Default directory of ~/save_map"))
        viz = declare(self, "viz_period", 2.0, "Seconds between point clouds", float_range=(0.1, 3600.0))
        report = declare(self, "report_period", 10.0, "Seconds between reports", float_range=(0.1, 3600.0))
        self.autosave_period = declare(self, "autosave_period", 0.0, "Seconds between autosaves (0 = off)",
                                       float_range=(0.0, 86400.0), read_only=True)
        resume = declare(self, "resume", False, "Load save_dir/autosave.npz at start", read_only=True)
        self.task_id = 0
        # Set when a task's start event switched the map before any frame of that task came: frames of
        # the task before that arrive within STALE_WINDOW_S were in flight when the event overtook them.
        self._stale_task: int | None = None
        self._stale_until = 0.0
        self._saved_version = -1
        self._subscribers = 0
        self.times: deque[float] = deque(maxlen=500)  # integration times of the last frames
        self.rejected = 0
        self.pub_updates = PipelinePublisher(self, MapBlockUpdate, "map_updates", UPDATES_QOS)
        self.pub_cloud = self.create_publisher(PointCloud2, "semantic_map/cloud", QoSProfile(depth=1))
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.pub_ack = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100))
        self.create_subscription(RGBDFrame, "frames", self._on_frame, pipeline(50))
        self.create_subscription(TaskEvent, "task_events", self._on_task, LATCHED)
        self.create_service(SaveMap, "~/save_map", self._save)
        self.create_service(LoadMap, "~/load_map", self._load)
        self.create_service(ResetMap, "~/reset_map", self._reset)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(viz, self._publish_cloud, clock=steady)
        self.create_timer(report, self._report, clock=steady)
        self.create_timer(0.5, self._snapshot_for_new_replicas, clock=steady)
        if self.autosave_period > 0:
            self.create_timer(self.autosave_period, self._autosave, clock=steady)
        if resume:
            self._resume()
        p = self.map.params
        self.get_logger().info(f"semantic map: {p['voxel_size'] * 100:.0f} cm voxels, blocks of {p['block_resolution']}^3, "
                               f"{p['measurement_model']} model, th_net {p['th_net']}, "
                               f"{'ground-truth labels' if self.use_gt else 'network predictions'}")

    # --- persistence ---------------------------------------------------------------------
    @property
    def autosave_path(self) -> Path:
        return self.save_dir / "autosave.npz"

    def _autosave(self) -> None:
        # An empty map (before the first frame, right after a clear) is not saved: a restart then resumes
        # the last map that had something in it, and frames of another task clear it as usual.
        if self.map.version == self._saved_version or self.map.block_count == 0:
            return
        t0 = time.perf_counter()
        tmp = self.save_dir / "autosave.partial.npz"
        try:
            self.save_dir.mkdir(parents=True, exist_ok=True)
            self.map.save(tmp)
            os.replace(tmp, self.autosave_path)  # atomic: a crash mid-write leaves the previous copy
            meta = self.save_dir / "autosave.json"
            meta.with_suffix(".partial").write_text(json.dumps({"task_id": self.task_id, "version": self.map.version}))
            os.replace(meta.with_suffix(".partial"), meta)
        except OSError as exc:
            self.get_logger().error(f"autosave to {self.autosave_path} failed ({exc}); the previous autosave is "
                                    "kept. Free disk space or change save_dir")
            return
        self._saved_version = self.map.version
        self.get_logger().debug(f"autosaved version {self.map.version} in {(time.perf_counter() - t0) * 1e3:.0f} ms")

    def _resume(self) -> None:
        if not self.autosave_path.exists():
            self.get_logger().info(f"resume: no {self.autosave_path} yet; starting with an empty map")
            return
        try:
            loaded = SemanticMap.load(self.autosave_path)
            meta = json.loads((self.save_dir / "autosave.json").read_text())
        except (OSError, ValueError, KeyError) as exc:
            self.get_logger().error(f"resume: {self.autosave_path} cannot be read ({exc}); starting with an empty map")
            return
        if not np.isclose(loaded.voxel_size, self.map.voxel_size) or loaded.block_resolution != self.map.block_resolution:
            self.get_logger().error(f"resume: {self.autosave_path} has {loaded.voxel_size} m voxels / blocks of "
                                    f"{loaded.block_resolution}, this mapper {self.map.voxel_size} / "
                                    f"{self.map.block_resolution}; starting with an empty map")
            return
        self.map, self.task_id, self._saved_version = loaded, int(meta["task_id"]), loaded.version
        self._publish_snapshot()
        self.get_logger().info(f"resumed the map of task {self.task_id} from {self.autosave_path}: "
                               f"{self.map.block_count} blocks, version {self.map.version}")

    def _publish_snapshot(self) -> None:
        header = Header(frame_id="map", stamp=self.get_clock().now().to_msg())
        self.pub_updates.publish(update_msg(self.map.export_blocks(), header, self.task_id, snapshot=True))

    def _snapshot_for_new_replicas(self) -> None:
        """A replica that joins late (or was restarted) would hold only the blocks touched after it
        joined: send everyone the whole map once (a snapshot replaces a replica's map)."""
        n = self.pub_updates.get_subscription_count()
        if n > self._subscribers and self.map.block_count:
            self._publish_snapshot()
            self.get_logger().info(f"a new map_updates subscriber: sent a snapshot ({self.map.block_count} blocks)")
        self._subscribers = n

    def _on_task(self, msg: TaskEvent) -> None:
        if msg.event == TaskEvent.EVENT_END:
            self._report()  # the map of the whole task, for reports (an evaluation records /diagnostics)
            if self.autosave_period > 0:
                self._autosave()
        elif msg.event == TaskEvent.EVENT_START and msg.task_id != self.task_id:
            self._stale_task, self.task_id = self.task_id, msg.task_id
            self._stale_until = time.monotonic() + STALE_WINDOW_S
            self._clear(f"task {msg.task_id} ('{msg.task_name}') started")
        elif msg.event == TaskEvent.EVENT_START:
            self.get_logger().info(f"task {msg.task_id} ('{msg.task_name}') started")

    def _clear(self, why: str) -> None:
        self.map.reset()
        header = Header(frame_id="map", stamp=self.get_clock().now().to_msg())
        self.pub_updates.publish(update_msg(touched_export(self.map, np.zeros((0, 3))), header, self.task_id,
                                            snapshot=True))
        self.get_logger().info(f"map cleared: {why}")

    def _on_frame(self, msg: RGBDFrame) -> None:
        if msg.task_id == self._stale_task and time.monotonic() < self._stale_until:
            # Dropping it keeps the new task's map; switching back would clear the map twice (seen live:
            # "map cleared: frames of task 1 arrive" right after task 2 started, then again for task 2).
            self.rejected += 1
            self.get_logger().warning(f"frame {msg.frame_index} of task {msg.task_id} arrived after task {self.task_id} "
                                      "started: dropped (in flight when the start event overtook it)",
                                      throttle_duration_sec=5.0)
            self.pub_ack.publish(FrameAck(header=msg.color.header, frame_index=msg.frame_index,
                                          node_name=self.get_fully_qualified_name(), dropped=True,
                                          reason=f"frame of task {msg.task_id} after task {self.task_id} started"))
            return
        if msg.task_id == self.task_id:
            self._stale_task = None     # the new task's frames are here: a later switch back is a real one
        if msg.task_id != self.task_id:
            # The frame's own task id is authoritative: task events travel on another topic and
            # may arrive before or after the first frames of their task.
            self.task_id = msg.task_id
            self._clear(f"frames of task {msg.task_id} arrive")
        version = self.map.version
        try:
            frame = frame_from_msg(msg)
            ids = probs = labels = None
            if self.use_gt:
                if frame.labels is None:
                    raise FrameRejected("use_ground_truth is set but the frame has no ground truth", "labels")
                labels = frame.labels
            elif msg.prediction.k:
                ids, probs = msg_to_probabilities(msg.prediction)
            t0 = time.perf_counter()
            stats = self.map.integrate(frame, labels=labels, top_k_ids=ids, top_k_probs=probs)
            self.times.append((time.perf_counter() - t0) * 1e3)
            if stats.relocalised:
                self.get_logger().warning(f"frame {msg.frame_index}: the pose jump was confirmed by "
                                          f"{self.map.relocalise_after} consecutive frames; accepted as a relocalisation")
        except (FrameRejected, ConversionError) as exc:
            self.rejected += 1
            self.get_logger().warning(f"frame {msg.frame_index} rejected: {exc}")
            self.pub_ack.publish(FrameAck(header=msg.color.header, frame_index=msg.frame_index,
                                          node_name=self.get_fully_qualified_name(), dropped=True, reason=str(exc)))
            export = touched_export(self.map, np.zeros((0, 3)))
        else:
            export = touched_export(self.map, self.map.blocks_touched_since(version))
        header = Header(frame_id="map", stamp=msg.header.stamp)
        self.pub_updates.publish(update_msg(export, header, self.task_id, snapshot=False))

    # --- services -----------------------------------------------------------------------
    def _save(self, req: SaveMap.Request, res: SaveMap.Response) -> SaveMap.Response:
        base = Path(req.path) if req.path else self.save_dir / f"map_task{self.task_id}_v{self.map.version}"
        try:
            base.parent.mkdir(parents=True, exist_ok=True)
            npz = self.map.save(base.with_suffix(".npz"))
            ply = base.with_suffix(".ply")
            self.map.export_mesh(ply)
        except OSError as exc:
            res.success, res.message = False, f"could not write the map to {base}: {exc}"
            self.get_logger().error(res.message)
            return res
        res.success, res.files = True, [str(npz), str(ply)]
        res.message = f"saved {self.map.block_count} blocks (version {self.map.version})"
        self.get_logger().info(f"{res.message} to {npz} and {ply}")
        return res

    def _load(self, req: LoadMap.Request, res: LoadMap.Response) -> LoadMap.Response:
        try:
            loaded = SemanticMap.load(req.path)
        except (OSError, ValueError, KeyError) as exc:
            res.success, res.message = False, f"could not load {req.path}: {exc}; the current map is kept"
            self.get_logger().error(res.message)
            return res
        if not np.isclose(loaded.voxel_size, self.map.voxel_size) or loaded.block_resolution != self.map.block_resolution:
            res.success = False
            res.message = (f"{req.path} has {loaded.voxel_size} m voxels / blocks of {loaded.block_resolution}, this "
                           f"mapper {self.map.voxel_size} / {self.map.block_resolution}; the current map is kept")
            return res
        self.map = loaded
        self._publish_snapshot()
        res.success, res.message = True, f"loaded {self.map.block_count} blocks from {req.path}"
        self.get_logger().info(res.message)
        return res

    def _reset(self, req: ResetMap.Request, res: ResetMap.Response) -> ResetMap.Response:
        self._clear("reset requested")
        res.success, res.message = True, "map cleared"
        return res

    # --- output on a period --------------------------------------------------------------
    def _publish_cloud(self) -> None:
        if self.pub_cloud.get_subscription_count() == 0 or self.map.block_count == 0:
            return
        ex = self.map.export_blocks()
        r = int(ex["block_resolution"])
        lv = ex["label_voxels"]
        n, rest = lv // r**3, lv % r**3
        zyx = np.stack([rest // (r * r), (rest // r) % r, rest % r], axis=1)
        xyz = (ex["block_keys"][n] * r + zyx[:, ::-1] + 0.5) * float(ex["voxel_size"])
        labels = ex["label_logp"].argmax(axis=1).astype(np.uint8)
        rgb = PALETTE[labels].astype(np.uint32)
        packed = np.zeros(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("label", "<u4")])
        packed["x"], packed["y"], packed["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        packed["rgb"] = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
        packed["label"] = labels
        fields = [PointField(name=nm, offset=4 * i, datatype=PointField.FLOAT32 if i < 3 else PointField.UINT32, count=1)
                  for i, nm in enumerate(["x", "y", "z", "rgb", "label"])]
        cloud = PointCloud2(header=Header(frame_id="map", stamp=self.get_clock().now().to_msg()), height=1,
                            width=len(packed), fields=fields, is_bigendian=False, point_step=20,
                            row_step=20 * len(packed), is_dense=True)
        cloud.data = array.array("B", packed.tobytes())
        self.pub_cloud.publish(cloud)

    def _report(self) -> None:
        st = self.map.stats()
        ms = list(self.times)
        values = {"task": self.task_id, "frames integrated": self.map.version, "frames rejected": self.rejected, "blocks": st.blocks,
                  "labelled voxels": st.labeled_voxels, "memory MB": round(st.total_bytes / 1e6, 1),
                  "integration median ms": round(float(np.median(ms)), 1) if ms else 0.0}
        self.pub_diag.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[
            DiagnosticStatus(level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(), message="mapping",
                             values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]))
        if ms:
            self.get_logger().info(", ".join(f"{k} {v}" for k, v in values.items()))


def main(args: list[str] | None = None) -> int:
    return run(MapperNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
