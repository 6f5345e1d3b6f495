"""segmentation: Fast-SCNN inference on the colour stream, with hot-swapped weights.

Inference runs in a worker thread on the newest frame only: when the network is slower than the
camera, older frames are skipped (never queued) and counted. New weights arrive as
clseg_msgs/Checkpoint; they are verified (SHA-256, optional HMAC signature, safetensors only,
architecture, class count and tensor shapes) and swapped in between two frames without blocking
the stream. A refused checkpoint is logged and the old weights stay.

Subscribed topics
  color/image_raw (sensor_msgs/Image)                     rgb8 / bgr8 / bgra8 / rgba8 colour.
  color/image_raw/compressed (sensor_msgs/CompressedImage) jpeg / png colour.
  checkpoints (clseg_msgs/Checkpoint, reliable, transient local)  new weights.
Published topics (same header as the colour image)
  segmentation/labels (sensor_msgs/Image, mono8)          NYU40 class id per pixel.
  segmentation/probabilities (clseg_msgs/ClassProbabilities)  top-k classes and probabilities on
                                                          the grid they are computed on (output_scale x the
                                                          network input, 80x60 by default), covering the image.
  segmentation/overlay (sensor_msgs/Image, rgb8)          palette blended on the image; only
                                                          computed while somebody subscribes.
  frame_acks (clseg_msgs/FrameAck)                        after each frame, when ack_frames.
  segmentation/weights_version (std_msgs/UInt64, latched) the checkpoint version in use, at start and after
                                                          every swap (the player's weights gate waits on it).
  /diagnostics (diagnostic_msgs/DiagnosticArray)          frames, skipped, malformed, median inference
                                                          and publish time, weights version; every
                                                          report period.
Parameters: the table in clseg_nodes/params/segmentation.py (the node declares from it; reference page:
docs/nodes/segmentation.md)."""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header, UInt64

from clseg_core.common.allocator import release_freed_memory
from clseg_core.common.run_events import RunEvents
from clseg_core.learning.checkpoint import (SHIPPED_CHECKPOINT, CheckpointError, load_checkpoint_bytes, load_hmac_key,
                                   load_weights, model_shapes)
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.nyu40 import NUM_CLASSES, PALETTE
from clseg_core.learning.segmenter import OnnxSegmenter, Segmenter
from clseg_msgs.msg import Checkpoint, ClassProbabilities, FrameAck
from clseg_nodes.conversions.core import ConversionError, array_to_image, compressed_to_rgb, image_to_array, probabilities_to_msg
from clseg_core.common.torch_device import resolve_device
from clseg_nodes.params.segmentation import PARAMS
from clseg_nodes.runtime.node import PipelinePublisher, declare_table, run, steady_clock
from clseg_nodes.qos import LATCHED, pipeline

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT


class SegmentationNode(Node):
    def __init__(self) -> None:
        super().__init__("segmentation")
        p = declare_table(self, PARAMS)
        self.events = RunEvents.from_env(self.get_name())   # facts for tools (clseg_core.common.run_events)
        ckpt = p["checkpoint"]
        h = p["input_height"]
        w = p["input_width"]
        device = p["device"]
        threads = p["threads"]
        self.k = p["k"]
        scale = p["output_scale"]
        backend = p["backend"]
        key_spec = p["hmac_key"]
        self.ack_frames = p["ack_frames"]
        period = p["report_period"]
        self.swap_policy = p["swap_policy"]
        device, why = resolve_device(device)
        if why:
            self.get_logger().warning(why)
        if backend == "auto":
            # onnxruntime: the same labels as torch (50 of 50 sample frames identical, probabilities within
            # 4e-6) at twice the frames/s on a CPU core (bench segmentation_node); it needs a fixed input size
            # and runs on the CPU only.
            backend = "onnxruntime" if device == "cpu" and h and w else "torch"
        self.hmac_key = load_hmac_key(key_spec) if key_spec else None

        model = build_model(NUM_CLASSES)
        self.shapes = model_shapes(model)
        meta = load_weights(model, Path(ckpt), ARCHITECTURE, NUM_CLASSES)
        size = (h, w) if h and w else None
        self.segmenter: Segmenter | OnnxSegmenter
        if backend == "torch":
            self.segmenter = Segmenter(model, input_size=size, device=device, threads=threads, k=self.k,
                                       output_scale=scale)
        else:
            if size is None:
                raise ValueError("the onnxruntime backend needs a fixed input size (input_height, input_width > 0)")
            self.segmenter = OnnxSegmenter.from_model(model, size, k=self.k, threads=threads, output_scale=scale)
        self.version = meta.version

        self.pub_labels = PipelinePublisher(self, Image, "segmentation/labels", pipeline(5))
        self.pub_probs = PipelinePublisher(self, ClassProbabilities, "segmentation/probabilities", pipeline(5))
        self.pub_overlay = self.create_publisher(Image, "segmentation/overlay", QoSProfile(depth=2))
        self.pub_ack = PipelinePublisher(self, FrameAck, "frame_acks", pipeline(100))
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.create_subscription(Image, "color/image_raw", self._on_image, qos_profile_sensor_data)
        self.create_subscription(CompressedImage, "color/image_raw/compressed", self._on_image, qos_profile_sensor_data)
        self.create_subscription(Checkpoint, "checkpoints", self._on_checkpoint, LATCHED)
        self.pub_version = self.create_publisher(UInt64, "segmentation/weights_version", LATCHED)
        self.pub_version.publish(UInt64(data=int(self.version)))

        self._pending = None
        self._cond = threading.Condition()
        self._running = True
        self.stats: dict[str, Any] = {"frames": 0, "skipped": 0, "bad": 0, "infer_ms": [], "publish_ms": []}
        self._worker = threading.Thread(target=self._work, daemon=True)
        self._worker.start()
        self.create_timer(period, self._report, clock=steady_clock())
        self.get_logger().info(f"Fast-SCNN ({backend}, {device}, {threads} thread(s), input "
                               f"{f'{w}x{h}' if size else 'image size'}), weights {ckpt} version {meta.version}")

    # --- frames --------------------------------------------------------------------------
    def _on_image(self, msg) -> None:
        with self._cond:
            if self._pending is not None:
                self.stats["skipped"] += 1  # the worker is busy: keep only the newest frame
            self._pending = msg
            self._cond.notify()

    def _work(self) -> None:
        while self._running:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or not self._running, timeout=0.5)
                msg, self._pending = self._pending, None
            if msg is not None:
                self._process(msg)

    def _process(self, msg) -> None:
        try:
            color = compressed_to_rgb(msg) if isinstance(msg, CompressedImage) else image_to_array(msg)
            if color.ndim != 3:
                raise ConversionError(f"colour image expected, got encoding '{msg.encoding}'")
        except ConversionError as exc:
            self.stats["bad"] += 1
            self.get_logger().warning(f"frame at {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d} dropped: {exc}",
                                      throttle_duration_sec=5.0)
            self._ack(msg, dropped=True, reason=str(exc))
            return
        t0 = time.perf_counter()
        labels, ids, probs = self.segmenter.predict_compact(np.ascontiguousarray(color))
        t1 = time.perf_counter()
        self.pub_labels.publish(array_to_image(labels, "mono8", msg.header))
        self.pub_probs.publish(probabilities_to_msg(ids, probs, NUM_CLASSES, msg.header))
        self.stats["infer_ms"].append((t1 - t0) * 1e3)
        self.stats["publish_ms"].append((time.perf_counter() - t1) * 1e3)
        if self.pub_overlay.get_subscription_count() > 0:
            overlay = (0.5 * color + 0.5 * PALETTE[labels]).astype(np.uint8)
            self.pub_overlay.publish(array_to_image(overlay, "rgb8", msg.header))
        self.stats["frames"] += 1
        self._ack(msg)

    def _ack(self, msg, dropped: bool = False, reason: str = "") -> None:
        if self.ack_frames:
            self.pub_ack.publish(FrameAck(header=msg.header, frame_index=self.stats["frames"],
                                          node_name=self.get_fully_qualified_name(), dropped=dropped, reason=reason))

    # --- weights -------------------------------------------------------------------------
    def _on_checkpoint(self, msg: Checkpoint) -> None:
        """Verify and load new weights here (the executor thread); the worker keeps running on the
        old ones and picks the new ones up at its next frame."""
        if self.swap_policy == "task_end":
            metrics = dict(zip(msg.metric_names, msg.metric_values))
            if metrics.get("task_end", 1.0) != 1.0:   # checkpoints of other publishers carry no such metric
                self.get_logger().info(f"checkpoint version {msg.version} (task {msg.task_id}, step "
                                       f"{msg.training_step}) is an intermediate one; not swapped in (swap_policy "
                                       "task_end)", throttle_duration_sec=30.0)
                return
        try:
            if msg.format != "safetensors":
                raise CheckpointError(f"format '{msg.format}' refused: only safetensors checkpoints are accepted")
            if not msg.sha256:
                raise CheckpointError("checkpoint has no sha256; the publisher must fill it")
            state, meta = load_checkpoint_bytes(bytes(msg.weights), ARCHITECTURE, NUM_CLASSES, sha256=msg.sha256,
                                                hmac_key=self.hmac_key, signature=msg.signature or None,
                                                expected_shapes=self.shapes)
            if meta.architecture != msg.architecture or meta.num_classes != msg.num_classes:
                raise CheckpointError(f"message says {msg.architecture}/{msg.num_classes} classes but the weights say "
                                      f"{meta.architecture}/{meta.num_classes}")
            t0 = time.perf_counter()
            self.segmenter.load_state_dict(state)
        except CheckpointError as exc:
            self.get_logger().error(f"checkpoint version {msg.version} refused, keeping version {self.version}: {exc}")
            return
        self.version = msg.version
        self.get_logger().info(f"swapped in checkpoint version {msg.version} (task {msg.task_id}, step "
                               f"{msg.training_step}) in {(time.perf_counter() - t0) * 1e3:.0f} ms")
        self.events.emit("checkpoint_swapped", version=int(msg.version), task=int(msg.task_id))
        self.pub_version.publish(UInt64(data=int(msg.version)))  # after the log line: the weights gate's order
        del state
        release_freed_memory()   # the swap's two networks' high-water mark (common/allocator.py)

    def _report(self) -> None:
        ms = self.stats["infer_ms"]
        if ms:
            values = {"frames": self.stats["frames"], "skipped": self.stats["skipped"], "malformed": self.stats["bad"],
                      "inference median ms": round(float(np.median(ms)), 1),
                      "publish median ms": round(float(np.median(self.stats["publish_ms"])), 1),
                      "weights version": self.version}
            self.pub_diag.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[
                DiagnosticStatus(level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(), message="segmenting",
                                 values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]))
            self.get_logger().info(f"{self.stats['frames']} frames, {self.stats['skipped']} skipped (camera faster than "
                                   f"the network), {self.stats['bad']} malformed; median inference {np.median(ms):.1f} ms, "
                                   f"publish {np.median(self.stats['publish_ms']):.1f} ms; weights version {self.version}")
            self.stats["infer_ms"] = ms[-1000:]
            self.stats["publish_ms"] = self.stats["publish_ms"][-1000:]

    def destroy_node(self) -> None:
        self._running = False
        with self._cond:
            self._cond.notify()
        self._worker.join(timeout=5)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(SegmentationNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
