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
                                                     (one update per received frame; losslessly
                                                     compressed with update_compression).
  semantic_map/cloud (sensor_msgs/PointCloud2)  labelled voxel centres (x, y, z, rgb, label), every
                                                viz_period while somebody subscribes.
  semantic_map/mesh (visualization_msgs/Marker) the labelled surface mesh (TRIANGLE_LIST, frame map,
                                                a palette colour per corner; at most mesh_max_triangles),
                                                every mesh_period while somebody subscribes (rebuilt
                                                when the map changed); one DELETE marker when the map
                                                lost its surface (cleared).
  /diagnostics (diagnostic_msgs/DiagnosticArray) timing, block / voxel counts, memory: every
                                                report_period and at the end of each task.
  frame_acks (clseg_msgs/FrameAck)              rejected frames, acknowledged as dropped.
Services
  ~/save_map (clseg_msgs/SaveMap)    PLY mesh coloured by label + reloadable .npz map.
  ~/load_map (clseg_msgs/LoadMap)    replace the map by a saved one (published as a snapshot).
  ~/reset_map (clseg_msgs/ResetMap)  clear the map.
Parameters: the table in clseg_nodes/params/mapper.py (the node declares from it; reference page:
docs/nodes/mapper.md).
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
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header
from visualization_msgs.msg import Marker

from clseg_core.common.files import atomic_write
from clseg_core.common.nyu40 import PALETTE
from clseg_core.common.run_events import RunEvents
from clseg_core.mapping.admission import FrameRejected
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_msgs.msg import FrameAck, MapBlockUpdate, RGBDFrame, TaskEvent
from clseg_msgs.srv import LoadMap, ResetMap, SaveMap
from clseg_nodes.conversions.core import ConversionError, msg_to_probabilities
from clseg_nodes.conversions.map import frame_from_msg, mesh_delete_marker, mesh_marker, update_msg, update_nbytes
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, run, steady_clock
from clseg_nodes.params.mapper import PARAMS
from clseg_nodes.params.semantic_map import map_kwargs
from clseg_nodes.qos import LATCHED, UPDATES_QOS, pipeline

# Seconds after a task's start event in which frames of the task before count as in flight (dropped, not
# a switch back): a frame overtaken by the event arrives within a pipeline latency; a recording whose frame
# task ids disagree with its events keeps sending them, and after this window they switch the map as before.
STALE_WINDOW_S = 2.0


class MapperNode(Node):
    def __init__(self) -> None:
        super().__init__("mapper")
        p = declare_table(self, PARAMS)
        self.map = SemanticMap(**map_kwargs(p))
        self.use_gt = p["use_ground_truth"]
        self.save_dir = Path(p["save_dir"])
        viz, report, resume = p["viz_period"], p["report_period"], p["resume"]
        self.autosave_period = p["autosave_period"]
        self.mesh_max_triangles = p["mesh_max_triangles"]
        self.compression = "" if p["update_compression"] == "none" else p["update_compression"]
        # The map's epoch goes up whenever the map is cleared or replaced (its version starts again); the last
        # mesh message sent and the (epoch, version) it shows, None when none was sent since the map last
        # had no surface.
        self._epoch = 0
        self._mesh: tuple[tuple[int, int], Marker] | None = None
        self.task_id = 0
        # Set when a task's start event switched the map before any frame of that task came: frames of
        # the task before that arrive within STALE_WINDOW_S were in flight when the event overtook them.
        self._stale_task: int | None = None
        self._stale_until = 0.0
        self._saved_version = -1
        self._subscribers = 0
        self.times: deque[float] = deque(maxlen=500)  # integration times of the last frames
        self.rejected = 0
        # The largest map update sent so far [bytes]. The buffers of the DDS samples and of the update's
        # arrays are reused at their largest size, so a new largest update can step the RSS up; each rise
        # is logged and emitted (run event update_high_water) so that a soak can tell such a step from others.
        self.largest_update = 0
        self.events = RunEvents.from_env(self.get_name())   # facts for tools (clseg_core.common.run_events)
        self.pub_updates = PipelinePublisher(self, MapBlockUpdate, "map_updates", UPDATES_QOS)
        self.pub_cloud = self.create_publisher(PointCloud2, "semantic_map/cloud", QoSProfile(depth=1))
        self.pub_mesh = self.create_publisher(Marker, "semantic_map/mesh", QoSProfile(depth=1))
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.pub_ack = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100))
        self.create_subscription(RGBDFrame, "frames", self._on_frame, pipeline(50))
        self.create_subscription(TaskEvent, "task_events", self._on_task, LATCHED)
        self.create_service(SaveMap, "~/save_map", self._save)
        self.create_service(LoadMap, "~/load_map", self._load)
        self.create_service(ResetMap, "~/reset_map", self._reset)
        steady = steady_clock()
        self.create_timer(viz, self._publish_cloud, clock=steady)
        if p["mesh_period"] > 0:
            self.create_timer(p["mesh_period"], self._publish_mesh, clock=steady)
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
            atomic_write(self.save_dir / "autosave.json", json.dumps({"task_id": self.task_id, "version": self.map.version}))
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
        self._epoch += 1
        self._publish_snapshot()
        self.get_logger().info(f"resumed the map of task {self.task_id} from {self.autosave_path}: "
                               f"{self.map.block_count} blocks, version {self.map.version}")

    def _publish_snapshot(self) -> None:
        header = Header(frame_id="map", stamp=self.get_clock().now().to_msg())
        self.pub_updates.publish(update_msg(self.map.export_blocks(), header, self.task_id, snapshot=True,
                                             compression=self.compression))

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
        self._epoch += 1
        header = Header(frame_id="map", stamp=self.get_clock().now().to_msg())
        self.pub_updates.publish(update_msg(self.map.export_blocks(np.zeros((0, 3))), header, self.task_id,
                                            snapshot=True, compression=self.compression))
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
            export = self.map.export_blocks(np.zeros((0, 3)))
        else:
            export = self.map.export_blocks(self.map.blocks_touched_since(version))
        header = Header(frame_id="map", stamp=msg.header.stamp)
        update = update_msg(export, header, self.task_id, snapshot=False, compression=self.compression)
        self.pub_updates.publish(update)
        self._note_update_size(update, msg.frame_index, len(export.block_keys))

    def _note_update_size(self, update: MapBlockUpdate, frame_index: int, blocks: int) -> None:
        nbytes = update_nbytes(update)
        if nbytes <= self.largest_update:
            return
        if nbytes > 1.1 * self.largest_update:   # a log line for a rise of 10 % or more; every rise is an event
            self.get_logger().info(f"largest map update so far: {nbytes / 1e6:.2f} MB ({blocks} blocks, frame "
                                   f"{frame_index})")
        self.largest_update = nbytes
        self.events.emit("update_high_water", bytes=nbytes, blocks=blocks, frame_index=frame_index)

    # --- services -----------------------------------------------------------------------
    def _save(self, req: SaveMap.Request, res: SaveMap.Response) -> SaveMap.Response:
        base = Path(req.path) if req.path else self.save_dir / f"map_task{self.task_id}_v{self.map.version}"
        try:
            base.parent.mkdir(parents=True, exist_ok=True)
            npz = self.map.save(base.with_suffix(".npz"))
        except OSError as exc:
            res.success, res.message = False, f"could not write the map to {base}: {exc}"
            self.get_logger().error(res.message)
            return res
        res.success, res.files = True, [str(npz)]
        res.message = f"saved {self.map.block_count} blocks (version {self.map.version})"
        # The mesh is a view of the map for people; a map with no surface yet (empty, or every voxel
        # below the weight threshold) has none, and that must not fail the save or kill the node.
        ply = base.with_suffix(".ply")
        try:
            self.map.export_mesh(ply)
            res.files.append(str(ply))
        except OSError as exc:
            res.message += f"; no mesh: could not write {ply}: {exc}"
        except (ValueError, RuntimeError) as exc:
            res.message += f"; no mesh: the map has no surface to mesh yet ({exc})"
        self.get_logger().info(f"{res.message}; files: {', '.join(res.files)}")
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
        self._epoch += 1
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
        xyz, labels = self.map.export_blocks().labelled_voxel_centres()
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

    def _publish_mesh(self) -> None:
        if self.pub_mesh.get_subscription_count() == 0:
            return
        header = Header(frame_id="map", stamp=self.get_clock().now().to_msg())
        state = (self._epoch, self.map.version)
        if self._mesh is None or self._mesh[0] != state:
            t0 = time.perf_counter()
            try:
                mesh = self.map.labelled_mesh(self.mesh_max_triangles)
            except (RuntimeError, ValueError) as exc:   # a view for people: it must not stop the mapper
                self.get_logger().warning(f"no mesh of map version {self.map.version}: {exc}",
                                          throttle_duration_sec=60.0)
                return
            if len(mesh) == 0:              # cleared, or no surface yet (too few observations)
                if self._mesh is not None:  # viewers drop the mesh of the map before
                    self.pub_mesh.publish(mesh_delete_marker(header))
                    self._mesh = None
                return
            self._mesh = (state, mesh_marker(mesh, header))
            self.get_logger().debug(f"mesh of map version {self.map.version}: {len(mesh)} triangles "
                                    f"({mesh.source_triangles} before decimation) in "
                                    f"{(time.perf_counter() - t0) * 1e3:.0f} ms")
        msg = self._mesh[1]
        msg.header = header
        self.pub_mesh.publish(msg)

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
