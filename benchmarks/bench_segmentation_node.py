"""Segmentation node benchmark: topic in -> topic out latency and frames/s on one CPU thread, beside
the bare forward pass and the bare `Segmenter.predict` of the same weights in the same run.

For each size the node runs as its own process (threads 1, network input = image size); this
process publishes one rgb8 image at a time and waits for both its labels and its probabilities
(same stamp). After each node frame this process runs the bare forward pass (normalised input ->
41-channel logits at the input size) and the bare predict, so the three are measured interleaved,
one at a time. The node's overhead is its median latency over the bare forward (and predict) median.

    ./clseg bench segmentation_node [--frames 100] [--backend torch|onnxruntime] [--output-scale 0.25]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
import torch
import yaml
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT, CheckpointMeta, load_weights, save_checkpoint
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.segmenter import OnnxSegmenter, Segmenter, normalize
from clseg_msgs.msg import ClassProbabilities
from clseg_nodes.conversions.core import array_to_image, stamp_ns, to_stamp
from clseg_tools.launcher import GraphRunner, load_graph
from benchmarks.spinning import BackgroundSpinner

SHIPPED = SHIPPED_CHECKPOINT


def stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"median {np.median(a):6.1f} ms  p95 {np.percentile(a, 95):6.1f} ms  {1000 / np.median(a):5.1f} frames/s"


def load_model(scratch: Path) -> tuple[torch.nn.Module, Path, str]:
    model = build_model(NUM_CLASSES).eval()
    if SHIPPED.is_file():
        load_weights(model, SHIPPED, ARCHITECTURE, NUM_CLASSES)
        return model, SHIPPED, "shipped checkpoint"
    path = scratch / "random.safetensors"
    save_checkpoint(path, model.state_dict(), CheckpointMeta(ARCHITECTURE, NUM_CLASSES))
    return model, path, "random weights (no shipped checkpoint)"


class Client(Node):
    def __init__(self) -> None:
        super().__init__("bench_segmentation_client")
        self.pub = self.create_publisher(Image, "/bench/color", qos_profile_sensor_data)
        self.got: dict[int, set[str]] = {}
        self.t_done: dict[int, float] = {}
        self.cond = threading.Condition()
        self.create_subscription(Image, "/segmentation/labels", lambda m: self._done(m, "labels"), QoSProfile(depth=10))
        self.create_subscription(ClassProbabilities, "/segmentation/probabilities",
                                 lambda m: self._done(m, "probs"), QoSProfile(depth=10))

    def _done(self, msg, kind: str) -> None:
        now = time.perf_counter()
        s = stamp_ns(msg.header.stamp)

        with self.cond:
            self.got.setdefault(s, set()).add(kind)
            if len(self.got[s]) == 2:
                self.t_done[s] = now
                self.cond.notify_all()


class Bare:
    """The bare forward pass and the bare `predict` of the same weights, in this process."""

    def __init__(self, model: torch.nn.Module, size: tuple[int, int], backend: str, scale: float,
                 image: np.ndarray) -> None:
        torch.set_num_threads(1)
        self.model, self.image = model, image
        self.seg = (Segmenter(model, size, threads=1, output_scale=scale) if backend == "torch"
                    else OnnxSegmenter.from_model(model, size, threads=1, output_scale=scale))
        self.x = normalize(torch.from_numpy(image)[None])

    @torch.inference_mode()
    def forward_ms(self) -> float:
        t0 = time.perf_counter()
        self.model(self.x)
        return (time.perf_counter() - t0) * 1e3

    def predict_ms(self) -> float:
        t0 = time.perf_counter()
        self.seg.predict(self.image)
        return (time.perf_counter() - t0) * 1e3


def bench_size(client: Client, ckpt: Path, size: tuple[int, int], frames: int, backend: str, scale: float,
               scratch: Path, bare: Bare) -> dict[str, list[float]]:
    """Node round trip, bare forward and bare predict, interleaved frame by frame (one at a time,
    so they never compete for a core, and machine load drifts hit all three alike)."""
    h, w = size
    g = scratch / f"seg_{w}x{h}_graph.yaml"
    g.write_text(yaml.safe_dump({"graph": {"name": "bench_seg", "nodes": [{
        "name": "segmentation", "executable": "segmentation",
        "parameters": {"checkpoint": str(ckpt), "input_height": h, "input_width": w, "threads": 1,
                       "backend": backend, "output_scale": scale, "report_period": 5.0},
        "remappings": {"color/image_raw": "/bench/color"}}]}}))
    log = open(scratch / f"seg_{w}x{h}.log", "w")
    runner = GraphRunner(load_graph(g), out=log)
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    deadline = time.monotonic() + 120
    while client.pub.get_subscription_count() == 0 or client.count_publishers("/segmentation/probabilities") == 0:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the segmentation node did not come up; see {scratch}")
        time.sleep(0.1)
    time.sleep(1.0)
    with client.cond:
        client.got.clear()
        client.t_done.clear()
    out: dict[str, list[float]] = {"node": [], "forward": [], "predict": []}
    try:
        for i in range(frames + 5):
            s = 10**9 + i
            msg = array_to_image(bare.image, "rgb8", Header(stamp=to_stamp(s), frame_id="camera_color_optical_frame"))
            t0 = time.perf_counter()
            client.pub.publish(msg)
            with client.cond:
                if not client.cond.wait_for(lambda: s in client.t_done, 10.0):
                    raise RuntimeError(f"no output for frame {i} within 10 s")
            node_ms = (client.t_done[s] - t0) * 1e3
            fwd_ms, pred_ms = bare.forward_ms(), bare.predict_ms()
            if i >= 5:  # warm-up
                out["node"].append(node_ms)
                out["forward"].append(fwd_ms)
                out["predict"].append(pred_ms)
    finally:
        runner.request_stop()
        t.join(timeout=30)
        log.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--backend", choices=["torch", "onnxruntime"], default="torch")
    ap.add_argument("--output-scale", type=float, default=0.25)
    args = ap.parse_args(argv)
    retain_freed_memory()  # as in every node process (clseg_core.common.allocator)
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    scratch = Path(tempfile.mkdtemp(prefix="clseg-bench-seg-"))
    model, ckpt, what = load_model(scratch)
    rng = np.random.default_rng(0)
    rclpy.init()
    client = Client()
    spinner = BackgroundSpinner(client)
    try:
        print(f"segmentation node benchmark: {what}, backend {args.backend}, one thread, top-k at "
              f"{args.output_scale} of the input, {args.frames} frames per size, one in flight")
        for size in ((240, 320), (480, 640)):
            image = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
            bare = Bare(model, size, args.backend, args.output_scale, image)
            r = bench_size(client, ckpt, size, args.frames, args.backend, args.output_scale, scratch, bare)
            node, fwd, pred = r["node"], r["forward"], r["predict"]
            h, w = size
            print(f"  {w}x{h}:")
            print(f"    node, topic in -> labels + probabilities out: {stats(node)}")
            print(f"    bare Segmenter.predict (resize, network, top-k): {stats(pred)}")
            print(f"    bare network forward pass (torch): {stats(fwd)}")
            print(f"    node overhead over the forward pass: {np.median(node) / np.median(fwd) - 1:+.0%}, "
                  f"over bare predict: {np.median(node) / np.median(pred) - 1:+.0%}")
        return 0
    finally:
        spinner.stop()
        client.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
