"""The trainer node over DDS: frames + a task end in, a checkpoint out that the segmentation node
swaps in; status, persistence and restart; test-split frames are never trained on."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import torch
import yaml

from clseg_core.learning.checkpoint import load_checkpoint_bytes
from clseg_core.learning.fast_scnn import ARCHITECTURE
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.replay_buffer import ReplayBuffer
from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import Checkpoint, FrameMeta, PseudoLabel, RGBDFrame, TaskEvent, TrainerStatus
from clseg_nodes.conversions.core import array_to_image, probabilities_to_msg, to_stamp
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import SpinningNode, launched, wait_for
from clseg_nodes.qos import pipeline

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
SIZE = (60, 80)


def _graph(tmp_path, out, extra=None):
    trainer = {"output_dir": str(out), "label_source": "ground_truth", "budget_steps": 3, "budget_epochs": 0.0,
               "batch_size": 2, "input_height": SIZE[0], "input_width": SIZE[1], "threads": 1, "settle_time": 0.5,
               "status_period": 0.3, "min_samples": 2, "guard_size": 0, **(extra or {})}
    nodes = [{"name": "segmentation", "executable": "segmentation",
              "parameters": {"input_height": SIZE[0], "input_width": SIZE[1]}},
             {"name": "trainer", "executable": "trainer", "parameters": trainer}]
    path = tmp_path / "trainer_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "trainer_test", "nodes": nodes}}))
    return path


@pytest.fixture(scope="module")
def frames():
    return list(generate_scene("source_b", 7, 8, SIZE[1], SIZE[0]))


def _frame_msg(f, index: int, task: int) -> RGBDFrame:
    msg = RGBDFrame(frame_index=index, task_id=task)
    msg.header.stamp = to_stamp(f.stamp_ns)
    msg.header.frame_id = "map"
    msg.color = array_to_image(f.color, "rgb8", msg.header)
    msg.ground_truth = array_to_image(f.labels.astype(np.uint8), "mono8", msg.header)
    return msg


def _send_task(pub_task, pub_meta, pub_frames, frames, test_from: int | None = None) -> None:
    """Task 1 as the graph sends it: start, every frame's meta (frames from `test_from` on in the test
    split), the frames, end."""
    pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_START))
    for i, f in enumerate(frames):
        test = test_from is not None and i >= test_from
        meta = FrameMeta(frame_index=i, task_id=1, split=FrameMeta.SPLIT_TEST if test else FrameMeta.SPLIT_TRAIN)
        meta.header.stamp = to_stamp(f.stamp_ns)
        pub_meta.publish(meta)
    time.sleep(0.5)
    for i, f in enumerate(frames):
        pub_frames.publish(_frame_msg(f, i, 1))
    pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_END))


def test_checkpoint_round_trip_to_the_segmentation_node_and_restart(tmp_path, frames):
    out = tmp_path / "trainer"
    node = SpinningNode("trainer_test")
    n = node.node
    got: list[Checkpoint] = []
    status: list[TrainerStatus] = []
    n.create_subscription(Checkpoint, "/checkpoints", got.append, LATCHED)
    n.create_subscription(TrainerStatus, "/trainer/status", status.append, LATCHED)
    pub_frames = n.create_publisher(RGBDFrame, "/frames/colour", pipeline(50))
    pub_meta = n.create_publisher(FrameMeta, "/frame_meta", QoSProfile(depth=50))
    pub_task = n.create_publisher(TaskEvent, "/task_events", LATCHED)
    try:
        with launched(_graph(tmp_path, out)) as g:
            g.wait_for_line("replay trainer:", 90)
            g.wait_for_line("Fast-SCNN", 90)
            wait_for(lambda: pub_frames.get_subscription_count() > 0 and pub_meta.get_subscription_count() > 0, 30,
                     "the trainer's subscriptions")
            # the last two frames are test frames: announced as such, they must not be trained on
            _send_task(pub_task, pub_meta, pub_frames, frames, test_from=6)
            g.wait_for_line("task 1 trained", 120)
            g.wait_for_line("swapped in checkpoint version 1 (task 1", 60)
            wait_for(lambda: got and status and status[-1].last_task_done == 1, 30, "checkpoint and status")
            msg = got[-1]
            state, meta = load_checkpoint_bytes(bytes(msg.weights), ARCHITECTURE, NUM_CLASSES, sha256=msg.sha256)
            assert (msg.version, msg.task_id, msg.training_step, meta.training_step) == (1, 1, 3, 3)
            # the message carries the metrics (task_end: what the segmentation node's swap_policy reads)
            metrics = dict(zip(msg.metric_names, msg.metric_values))
            assert metrics["task_end"] == 1.0 and metrics["train_loss"] > 0, metrics
            assert "training on 6 samples" in g.output and "2 test-split frames left out" in g.output, g.output
            assert status[-1].buffer_size >= 1 and status[-1].buffer_bytes > 0
        assert (out / "task_01.safetensors").exists() and (out / "latest.safetensors").exists()
        assert ReplayBuffer.load(out / "buffer").task_sizes() == {1: 1}  # P-10 of 6 samples
        # a restart continues: same version, the done task is not trained again, latest is republished
        got.clear()
        with launched(_graph(tmp_path, out)) as g:
            g.wait_for_line("resumed from", 90)
            g.wait_for_line("swapped in checkpoint version 1", 90)
            assert "tasks done [1]" in g.output
    finally:
        node.close()


def test_bad_parameters_are_refused(tmp_path):
    with launched(_graph(tmp_path, tmp_path / "t", {"label_source": "labels"})) as g:
        g.wait_for_line("label_source must be", 60)
    with launched(_graph(tmp_path, tmp_path / "t2", {"buffer_size": "10 percent"})) as g:
        g.wait_for_line("must be 'P-<percent>'", 60)


def test_labels_that_come_after_the_task_end_are_waited_for(tmp_path, frames):
    """The hindsight pass publishes a task's labels only seconds after its end (map refinement, ray
    casts): with no label yet, the trainer waits up to label_timeout, not just settle_time."""
    node = SpinningNode("trainer_late_labels")
    n = node.node
    pub_frames = n.create_publisher(RGBDFrame, "/frames/colour", pipeline(50))
    pub_task = n.create_publisher(TaskEvent, "/task_events", LATCHED)
    try:
        with launched(_graph(tmp_path, tmp_path / "late", {"label_timeout": 30.0})) as g:
            g.wait_for_line("Fast-SCNN", 90)
            wait_for(lambda: pub_frames.get_subscription_count() > 0 and pub_task.get_subscription_count() > 0, 30,
                     "the trainer's subscriptions")
            pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_START))
            time.sleep(0.5)
            pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_END))
            g.wait_for_line("waiting up to 30 s for its first label", 30)
            time.sleep(2.0)                         # 4 x settle_time without a label
            for i, f in enumerate(frames):
                pub_frames.publish(_frame_msg(f, i, 1))
            g.wait_for_line("task 1 trained", 120)
            assert "training on 8 samples" in g.output and "not trained" not in g.output, g.output
    finally:
        node.close()


def test_weights_that_forget_the_earlier_tasks_are_refused(tmp_path, frames):
    """Acceptance check before a swap: training that wrecks the network (a learning rate 100x too
    high, labels of one class) loses accuracy on task 0's guard frames (ground truth never trained on), so the new weights
    are refused, kept on disk, and the previous weights are republished for the task."""
    from clseg_core.io import converters as cv
    from clseg_core.learning.checkpoint import load_checkpoint
    from clseg_core.sim.sample import SceneSpec, synth_scenes
    bag0 = cv.write_scenes(tmp_path / "task0", synth_scenes([SceneSpec("source_b", 7, 8, 0)], SIZE[1], SIZE[0]),
                           log=lambda m: None)
    out = tmp_path / "guard"
    extra = {"pretrain_bag": str(bag0), "lr_max": 5.0, "budget_steps": 12, "accept_max_drop": 0.02, "guard_size": 2}
    node = SpinningNode("trainer_guard")
    n = node.node
    got: list[Checkpoint] = []
    n.create_subscription(Checkpoint, "/checkpoints", got.append, LATCHED)
    pub_frames = n.create_publisher(RGBDFrame, "/frames/colour", pipeline(50))
    pub_task = n.create_publisher(TaskEvent, "/task_events", LATCHED)
    try:
        with launched(_graph(tmp_path, out, extra)) as g:
            g.wait_for_line("pre-training task 0:", 90)
            g.wait_for_line("Fast-SCNN", 90)
            wait_for(lambda: pub_frames.get_subscription_count() > 0 and pub_task.get_subscription_count() > 0, 30,
                     "the trainer's subscriptions")
            pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_START))
            time.sleep(0.5)
            for i, f in enumerate(frames):   # labels that teach one class everywhere: forgetting for sure
                pub_frames.publish(_frame_msg(replace(f, labels=np.full_like(f.labels, 5)), i, 1))
            pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_END))
            g.wait_for_line("task 1 trained", 120)
            assert "new weights refused" in g.output and "REFUSED, previous weights republished" in g.output, g.output
            # judged on task-0 frames never trained on (not the buffer's replayed ones); task 1 sets 2 aside
            assert "% on 2 guard samples" in g.output and "training on 6 samples" in g.output, g.output
            assert "2 set aside to judge later tasks' weights" in g.output, g.output
            wait_for(lambda: got and got[-1].task_id == 1, 30, "the republished checkpoint")
    finally:
        node.close()
    guard = ReplayBuffer.load(out / "guard")
    assert guard.task_sizes() == {0: 2, 1: 2}
    buffered = {s.frame_index for s in ReplayBuffer.load(out / "buffer").samples if s.task_id == 0}
    assert not buffered & {s.frame_index for s in guard.samples if s.task_id == 0}   # never a replayed frame
    refused, _ = load_checkpoint(out / "task_01.refused.safetensors", ARCHITECTURE, NUM_CLASSES)
    kept, meta = load_checkpoint(out / "task_01.safetensors", ARCHITECTURE, NUM_CLASSES)
    assert meta.metrics["accepted"] == 0.0 and meta.metrics["guard_acc_after"] < meta.metrics["guard_acc_before"]
    from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
    shipped, _ = load_checkpoint(SHIPPED_CHECKPOINT, ARCHITECTURE, NUM_CLASSES)
    floats = [k for k, v in kept.items() if v.is_floating_point() and v.numel() > 100]
    assert all(torch.allclose(kept[k].float(), shipped[k].float(), atol=1e-2) for k in floats)  # the previous weights
    assert not all(torch.allclose(refused[k].float(), shipped[k].float(), atol=1e-2) for k in floats)


def test_a_task_is_trained_once_every_hindsight_label_is_in_not_after_settle_time(tmp_path, frames):
    """Each hindsight label carries its pass's total (PseudoLabel.task_label_count): the trainer trains
    when it holds them all, whatever the gaps between them, instead of guessing from a quiet time (at
    settle_time 2 s a loaded machine once trained a task on its first label only)."""
    node = SpinningNode("trainer_label_count")
    n = node.node
    pub_frames = n.create_publisher(RGBDFrame, "/frames/colour", pipeline(50))
    pub_task = n.create_publisher(TaskEvent, "/task_events", LATCHED)
    pub_labels = n.create_publisher(PseudoLabel, "/pseudo_labels/hindsight", pipeline(50))
    extra = {"label_source": "pseudo_label", "settle_time": 600.0, "label_timeout": 600.0}
    try:
        with launched(_graph(tmp_path, tmp_path / "count", extra)) as g:
            g.wait_for_line("Fast-SCNN", 90)
            wait_for(lambda: all(p.get_subscription_count() > 0 for p in (pub_frames, pub_task, pub_labels)), 30,
                     "the trainer's subscriptions")
            pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_START))
            for i, f in enumerate(frames):
                pub_frames.publish(_frame_msg(f, i, 1))
            time.sleep(0.5)
            pub_task.publish(TaskEvent(task_id=1, task_name="room", event=TaskEvent.EVENT_END))
            for i, f in enumerate(frames):
                if i == len(frames) - 1:
                    time.sleep(3.0)                 # a gap longer than the old settle_time
                    assert "task 1: training on" not in g.output, g.output
                label = PseudoLabel(frame_index=i, task_id=1, mode=PseudoLabel.MODE_HINDSIGHT,
                                    task_label_count=len(frames))
                label.header.stamp = to_stamp(f.stamp_ns)
                ids = np.stack([f.labels.astype(np.uint8), np.zeros_like(f.labels, np.uint8),
                                np.zeros_like(f.labels, np.uint8)])
                probs = np.stack([np.full(f.labels.shape, 0.9, np.float32)] + [np.zeros(f.labels.shape, np.float32)] * 2)
                label.top_k = probabilities_to_msg(ids, probs, NUM_CLASSES, label.header)
                pub_labels.publish(label)
            g.wait_for_line("task 1 trained", 120)          # long before settle_time's 600 s
            assert f"training on {len(frames)} samples" in g.output, g.output
            assert "then none for" not in g.output, g.output
    finally:
        node.close()
