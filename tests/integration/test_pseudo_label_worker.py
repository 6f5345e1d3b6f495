"""The pseudo-label node's hindsight worker from the node's side: a pass that fails loses only the rest
of its own task's labels, and a worker that dies is replaced for the next task."""
from __future__ import annotations

import os
import signal
import time

import numpy as np

from clseg_core.mapping.hindsight import depth_to_mm
from clseg_core.sim.synth import generate_scene


def _spin_until(rclpy, node, predicate, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "the hindsight worker's results did not come"
        rclpy.spin_once(node, timeout_sec=0.1)


def test_a_failed_pass_and_a_dead_worker_cost_only_their_own_labels():
    import rclpy
    from std_msgs.msg import Header
    from clseg_nodes.pseudo_label_node import PseudoLabelNode, View
    f = next(iter(generate_scene("source_a", 5, 1, 80, 60)))
    depth_mm = depth_to_mm(f.depth_m())

    def view(task: int, depth: np.ndarray) -> View:
        return View(header=Header(), frame_index=0, task_id=task, K=f.K, T=f.T_map_camera, width=f.width,
                    height=f.height, keyframe=True, depth_mm=depth, color=f.color.copy())

    rclpy.init(args=["--ros-args", "-p", "mode:=hindsight"])   # the node is built on the default context
    try:
        node = PseudoLabelNode()
        try:
            assert node.worker is not None
            # task 1: the second keyframe's depth has the wrong size, so its label fails in the worker
            node.keyframes[1] = [view(1, depth_mm), view(1, np.zeros((7, 7), np.uint16)), view(1, depth_mm)]
            node._hindsight(1)
            _spin_until(rclpy, node, lambda: not node.running, 120)
            assert node.count == 1                      # the first label; the rest of task 1 is lost
            # task 2: the worker goes on
            node.keyframes[2] = [view(2, depth_mm)]
            node._hindsight(2)
            _spin_until(rclpy, node, lambda: not node.running, 120)
            assert node.count == 2
            # task 3: the worker dies before it is done; the node replaces it, and task 4 is labelled
            first = node.worker
            os.kill(first.ready.result(timeout=60), signal.SIGKILL)
            node.keyframes[3] = [view(3, depth_mm)]
            node._hindsight(3)
            _spin_until(rclpy, node, lambda: not node.running, 120)
            assert node.count == 2 and node.worker is not first
            node.keyframes[4] = [view(4, depth_mm), view(4, depth_mm)]
            node._hindsight(4)
            _spin_until(rclpy, node, lambda: not node.running, 120)
            assert node.count == 4
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_stopping_the_node_during_a_pass_loses_its_labels_quietly(caplog):
    """Stopping the worker fails the pass's queued Futures after the node's guard condition is gone; their
    callbacks must not try to wake the node then (a Ctrl-C'd replay graph logged an InvalidHandle
    traceback per Future)."""
    import rclpy
    from std_msgs.msg import Header
    from clseg_nodes.pseudo_label_node import PseudoLabelNode, View
    f = next(iter(generate_scene("source_a", 5, 1, 80, 60)))
    depth_mm = depth_to_mm(f.depth_m())
    rclpy.init(args=["--ros-args", "-p", "mode:=hindsight"])
    try:
        node = PseudoLabelNode()
        try:
            node.keyframes[1] = [View(header=Header(), frame_index=i, task_id=1, K=f.K, T=f.T_map_camera,
                                      width=f.width, height=f.height, keyframe=True, depth_mm=depth_mm,
                                      color=f.color.copy()) for i in range(40)]
            node._hindsight(1)
            _spin_until(rclpy, node, lambda: node.running[0].run.started.done(), 120)   # the pass is under way
            labels = node.running[0].run.labels
        finally:
            node.destroy_node()
        deadline = time.monotonic() + 30
        while not all(fut.done() for fut in labels) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        assert all(fut.done() for fut in labels)
        assert not [r for r in caplog.records if r.name == "concurrent.futures"], caplog.text
    finally:
        rclpy.shutdown()
