"""Helpers for tests that run real rclpy nodes over DDS: a spinning test node and a launched graph."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo

from clseg_msgs.msg import RGBDFrame
from clseg_nodes.conversions.core import T_to_pose, array_to_image, to_stamp
from clseg_nodes.runtime.teardown import bounded_teardown

ROOT = Path(__file__).resolve().parents[1]
# pose_intake's inputs remapped onto the standard bag layout (bags/README.md), ground truth and frame meta included
CAMERA_REMAPS = {"color/image_raw": "/camera/color/image_raw", "depth/image_raw": "/camera/depth/image_raw",
                 "color/camera_info": "/camera/color/camera_info", "frame_meta": "/frame_meta",
                 "ground_truth/labels": "/ground_truth/labels"}


def rgbd_frame_msg(f, index: int = 0, task: int = 0) -> RGBDFrame:
    """A synthetic SensorFrame `f` as pose intake publishes a keyframe: colour, depth (32FC1), ground
    truth, camera info and the camera-to-map pose, stamped with the frame's stamp in the map frame."""
    msg = RGBDFrame(frame_index=index, task_id=task, is_keyframe=True)
    msg.header.stamp = to_stamp(f.stamp_ns)
    msg.header.frame_id = "map"
    msg.color = array_to_image(f.color, "rgb8", msg.header)
    msg.depth = array_to_image(f.depth.astype(np.float32), "32FC1", msg.header)
    msg.ground_truth = array_to_image(f.labels.astype(np.uint8), "mono8", msg.header)
    msg.camera_info = CameraInfo(header=msg.header, height=f.color.shape[0], width=f.color.shape[1])
    msg.camera_info.k = [float(x) for x in np.asarray(f.K, dtype=np.float64).ravel()]
    msg.camera_to_map = T_to_pose(f.T_map_camera)
    return msg


class SpinningNode:
    """An rclpy node in its own context, spun by a background thread for the duration of a test."""

    def __init__(self, name: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5)
        with bounded_teardown():   # a Fast DDS teardown hang ends the suite with stacks, not at CI's limit
            self.executor.shutdown()
            self.node.destroy_node()
            rclpy.shutdown(context=self.context)


def wait_for(predicate: Callable[[], bool], timeout: float, what: str | Callable[[], str]) -> None:
    """Poll until predicate() holds; `what` may be a callable, evaluated at the timeout (e.g. to show a
    graph's output as it is then, not as it was when the wait began)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what() if callable(what) else what}")


class LaunchedGraph:
    """`./clseg launch <graph>` as a child process; its output is collected in `self.output`."""

    def __init__(self, graph_file: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "clseg_tools.cli", "launch", str(graph_file)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for_line(self, text: str, timeout: float = 30.0) -> None:
        wait_for(lambda: any(text in line for line in self.lines) or self.proc.poll() is not None, timeout,
                 f"'{text}' in the launcher output:\n{self.output}")
        if not any(text in line for line in self.lines):
            raise AssertionError(f"launcher exited ({self.proc.returncode}) before printing '{text}':\n{self.output}")

    def wait(self, timeout: float) -> int:
        """The launcher's exit code once it has exited on its own; on a timeout an AssertionError with its
        output so far and the node processes still alive, so that a hang says where it is."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            alive = [p for p in self.pids() if pid_alive(p)]
            raise AssertionError(f"launcher still running after {timeout:.0f} s; node pids alive: {alive}; "
                                 f"output so far:\n{self.output}") from None
        self._reader.join(timeout=5)
        return code

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        code = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return code

    def pids(self) -> list[int]:
        """The node pids the launcher reported when it started them."""
        found = (re.search(r"\bpid (\d+)", line) for line in self.lines if line.startswith("[launch] started "))
        return [int(m.group(1)) for m in found if m]   # "(pkg/exe, pid N)" or "(pkg/exe, pid N, respawn K)"


@contextmanager
def launched(graph_file: Path) -> Iterator[LaunchedGraph]:
    graph = LaunchedGraph(graph_file)
    try:
        yield graph
    finally:
        if graph.proc.poll() is None:
            graph.stop()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); treat it as gone.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


# --- a player and a recorder (test_player_recorder, test_bag_source) ----------------------------------
COLOR = "/camera/color/image_raw"


def graph_file(tmp_path: Path, player: dict, recorder: dict | None, name: str = "g") -> Path:
    """A graph file of a player (and a recorder, unless None) with these parameters over params/."""
    nodes = []
    if recorder is not None:
        nodes.append({"name": "recorder", "executable": "recorder", "required": False,
                      "params": [str(ROOT / "params" / "recorder.yaml")],
                      "parameters": {"discovery_period": 0.2, **recorder}})
    nodes.append({"name": "player", "executable": "player", "params": [str(ROOT / "params" / "player.yaml")],
                  "parameters": player})
    path = tmp_path / f"{name}_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": name, "use_sim_time": True, "nodes": nodes}}))
    return path


def play_and_record(tmp_path: Path, bag: Path, lockstep: bool, rate: float) -> tuple[Path, str]:
    """Play `bag` into a recorder (lockstep: acknowledged frame by frame); (recorded bag, graph output)."""
    out = tmp_path / "recorded"
    player = {"bag": str(bag), "rate": rate, "wait_for_subscribers": True}
    recorder = {"output": str(out)}
    if lockstep:
        player.update(lockstep=True, lockstep_nodes=["recorder"])
        recorder["ack_topic"] = COLOR
    with launched(graph_file(tmp_path, player, recorder)) as g:
        code = g.wait(300)
    assert code == 0, g.output
    return out, g.output
