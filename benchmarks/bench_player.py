"""Player benchmark: 640x480 RGB-D frames from a bag through the player node to a subscriber in
another process, at rate 1.0 and at the maximum rate (rate 0).

The bag is the real 7-Scenes sequence when ../shared/data is there (converted first), else a bag
of random 640x480 frames of the same size. Prints, per rate: frames/s published, real-time factor
(bag seconds per wall second), and frames the subscriber received (colour and depth).

    ./clseg bench player [--bag BAG] [--frames 100]
"""
from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np
import rclpy
import yaml
from rclpy.node import Node
from rclpy.qos import QoSProfile
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import CameraInfo, Image
from tf2_msgs.msg import TFMessage

from clseg_core.io import converters as cv
from clseg_core.io.bag_io import FrameBagWriter
from clseg_core.common.frames import SensorFrame
from clseg_tools.launcher import GraphRunner, load_graph
from benchmarks.spinning import BackgroundSpinner
from clseg_core.common.paths import ROOT

SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes-kinect"


def make_bag(out: Path, frames: int) -> tuple[Path, str]:
    if SEVEN_SCENES.is_dir():
        seqs = [SEVEN_SCENES / "seq-a", SEVEN_SCENES / "seq-b"]
        scenes = [cv.Scene(s.name, partial(cv.seven_scenes, s), i + 1) for i, s in enumerate(seqs)]
        return cv.write_scenes(out, scenes, log=lambda m: None), "7-Scenes seq-a + seq-b (real Kinect frames)"
    rng = np.random.default_rng(0)
    K = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
    with FrameBagWriter(out) as w:
        for i in range(frames):
            w.write_frame(SensorFrame(stamp_ns=10**9 + i * 33_333_333,
                                      color=rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
                                      depth=rng.integers(0, 5000, (480, 640), dtype=np.uint16), K=K,
                                      T_map_camera=np.eye(4)))
    return out, "random 640x480 frames (../shared/data not found)"


class Counter(Node):
    def __init__(self) -> None:
        super().__init__("bench_player_counter")
        self.counts = {"color": 0, "depth": 0}
        qos = QoSProfile(depth=10)
        self.create_subscription(Image, "/camera/color/image_raw", lambda m: self._inc("color"), qos, raw=True)
        self.create_subscription(Image, "/camera/depth/image_raw", lambda m: self._inc("depth"), qos, raw=True)
        # The other topics of a frame, so that the player's wait for subscribers is satisfied.
        for msg_type, topic in ((CameraInfo, "/camera/color/camera_info"), (TFMessage, "/tf"),
                                (PoseStamped, "/camera/pose")):
            self.create_subscription(msg_type, topic, lambda m: None, qos, raw=True)

    def _inc(self, key: str) -> None:
        self.counts[key] += 1


def run_once(bag: Path, rate: float, scratch: Path, counter: Counter) -> tuple[dict, str]:
    counter.counts = {"color": 0, "depth": 0}
    g = scratch / f"player_{rate}_graph.yaml"
    g.write_text(yaml.safe_dump({"graph": {"name": "bench_player", "nodes": [{
        "name": "player", "executable": "player",
        "parameters": {"bag": str(bag), "rate": rate, "wait_for_subscribers": True, "start_delay": 0.5,
                       "topics": ["/camera/color/image_raw", "/camera/depth/image_raw",
                                  "/camera/color/camera_info", "/tf", "/camera/pose"]}}]}}))
    log_path = scratch / f"player_{rate}.log"
    with open(log_path, "w") as log:
        GraphRunner(load_graph(g), out=log).run()
    time.sleep(0.5)  # let the last messages arrive
    return dict(counter.counts), log_path.read_text()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=None, help="a standard-layout bag (default: made here)")
    ap.add_argument("--frames", type=int, default=100, help="frames of the random bag")
    args = ap.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    scratch = Path(tempfile.mkdtemp(prefix="clseg-bench-player-"))
    bag, what = (args.bag, str(args.bag)) if args.bag else make_bag(scratch / "bench_bag", args.frames)
    rclpy.init()
    counter = Counter()
    spinner = BackgroundSpinner(counter)
    try:
        print(f"player benchmark: {what}, 640x480 rgb8 + 16UC1 depth + camera info + tf + pose per frame")
        for rate in (1.0, 0.0):
            counts, log = run_once(bag, rate, scratch, counter)
            m = re.search(r"done: (\d+) messages, (\d+) frames in ([\d.]+) s \(([\d.]+) frames/s, ([\d.]+)x real time, "
                          r"(\d+) MB/s\)", log)
            if not m:
                print(f"  rate {rate}: the player did not finish; log:\n{log}")
                return 1
            frames = int(m.group(2))
            print(f"  rate {'1.0' if rate else 'max'}: {frames} frames in {m.group(3)} s = {m.group(4)} frames/s, "
                  f"{m.group(5)}x real time, {m.group(6)} MB/s; subscriber received {counts['color']}/{frames} color, "
                  f"{counts['depth']}/{frames} depth")
        return 0
    finally:
        spinner.stop()
        counter.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
