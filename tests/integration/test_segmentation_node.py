"""The segmentation node on a real graph (player -> segmentation -> recorder): labels and top-k of
the right size and header for every frame, equal to the ROS-free core's forward pass; a checkpoint
hot-swapped mid-stream changes the output without dropping a frame; wrong, corrupt, pickled and
unsigned (when signing is on) checkpoints are refused and the old weights stay."""
from __future__ import annotations

import array
import hashlib
import io

import numpy as np
import pytest
import torch
import yaml
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from bag_fixtures import write_random_bag
from clseg_core.io.bag_io import open_reader, read_frames, typestore
from clseg_core.learning.checkpoint import CheckpointMeta, checkpoint_bytes, save_checkpoint, sign
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.segmenter import Segmenter
from clseg_msgs.msg import Checkpoint
from ros_helpers import SpinningNode, launched, wait_for

SIZE = (48, 64)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def model(seed: int):
    torch.manual_seed(seed)
    return build_model(NUM_CLASSES).eval()


def checkpoint_msg(m, version: int, key: bytes | None = None, architecture=ARCHITECTURE, num_classes=NUM_CLASSES,
                   data: bytes | None = None) -> Checkpoint:
    data = data if data is not None else checkpoint_bytes(m.state_dict(), CheckpointMeta(architecture, num_classes, version))
    msg = Checkpoint(architecture=architecture, num_classes=num_classes, version=version, format="safetensors",
                     sha256=hashlib.sha256(data).hexdigest(), signature=sign(data, key) if key else "")
    msg.weights = array.array("B", data)
    return msg


def graph(tmp_path, bag, ckpt, out, rate, extra=None):
    nodes = [
        {"name": "recorder", "executable": "recorder", "required": False,
         "parameters": {"output": str(out), "topics": ["/segmentation/labels", "/segmentation/probabilities"],
                        "ack_topic": "/segmentation/labels", "discovery_period": 0.2}},
        {"name": "segmentation", "executable": "segmentation",
         "parameters": {"checkpoint": str(ckpt), "input_height": SIZE[0], "input_width": SIZE[1], **(extra or {})},
         "remappings": {"color/image_raw": "/camera/color/image_raw"}},
        {"name": "player", "executable": "player",
         "parameters": {"bag": str(bag), "rate": rate, "lockstep": True, "lockstep_nodes": ["recorder"],
                        "lockstep_timeout": 20.0, "start_delay": 2.0,
                        "wait_for_topics": ["/camera/color/image_raw"]}},
    ]
    path = tmp_path / "seg_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "seg", "use_sim_time": True, "nodes": nodes}}))
    return path


def recorded_labels(out):
    ts = typestore()
    r = open_reader(out)
    try:
        msgs = {"labels": [], "probs": []}
        for c, _t, raw in r.messages():
            m = ts.deserialize_cdr(raw, c.msgtype)
            msgs["labels" if c.topic.endswith("labels") else "probs"].append(m)
        return msgs
    finally:
        r.close()


def offline(m, bag):
    seg = Segmenter(m, input_size=SIZE, threads=1, output_scale=0.25)  # the node's default
    return [seg.predict(bf.frame.color)[0] for bf in read_frames(bag)]


def test_every_frame_is_labelled_like_the_core_and_hot_swap_drops_nothing(tmp_path):
    bag = write_random_bag(tmp_path / "src", n=24)
    a, b = model(0), model(1)
    ckpt = tmp_path / "a.safetensors"
    save_checkpoint(ckpt, a.state_dict(), CheckpointMeta(ARCHITECTURE, NUM_CLASSES, version=1))
    pred_a, pred_b = offline(a, bag), offline(b, bag)
    assert sum((x == y).mean() < 0.9 for x, y in zip(pred_a, pred_b)) == 24  # the two nets really differ
    node = SpinningNode("swap_test")
    seen = []
    pub = node.node.create_publisher(Checkpoint, "/checkpoints", LATCHED)
    node.node.create_subscription(Image, "/segmentation/labels", lambda m: seen.append(m), QoSProfile(depth=50))
    try:
        with launched(graph(tmp_path, bag, ckpt, tmp_path / "out", rate=0.15)) as g:
            wait_for(lambda: len(seen) >= 6, 120, f"6 label images\n{g.output}")
            pub.publish(checkpoint_msg(b, version=2))
            code = g.wait(300)
        assert code == 0, g.output
    finally:
        node.close()
    assert "swapped in checkpoint version 2" in g.output
    rec = recorded_labels(tmp_path / "out")
    labels, probs = rec["labels"], rec["probs"]
    assert len(labels) == 24 and len(probs) == 24, g.output  # no frame dropped
    frames = list(read_frames(bag))
    which = []
    for lab, pr, bf, pa, pb in zip(labels, probs, frames, pred_a, pred_b):
        assert (lab.height, lab.width, lab.encoding) == (48, 64, "mono8")
        assert lab.header.stamp.sec * 10**9 + lab.header.stamp.nanosec == bf.frame.stamp_ns
        # the top-k grid of output_scale 0.25 x the 64x48 input; its rank 0 upsampled is the label image
        assert (pr.k, pr.num_classes, pr.height, pr.width) == (3, NUM_CLASSES, 12, 16)
        got = np.asarray(lab.data, np.uint8).reshape(48, 64)
        top1 = np.asarray(pr.class_ids, np.uint8)[:12 * 16].reshape(12, 16)
        np.testing.assert_array_equal(np.repeat(np.repeat(top1, 4, 0), 4, 1), got)
        if np.array_equal(got, pa):
            which.append("a")
        elif np.array_equal(got, pb):
            which.append("b")
        else:
            pytest.fail(f"frame labels equal neither network's offline prediction ({(got == pa).mean():.3f} / "
                        f"{(got == pb).mean():.3f} agreement)")
    assert which[0] == "a" and which[-1] == "b"
    assert which == sorted(which), which  # one switch, never back


@pytest.fixture(scope="module")
def running_node(tmp_path_factory):
    """A segmentation node with signing required, checkpoint version 1 (model a)."""
    tmp = tmp_path_factory.mktemp("refuse")
    key = b"test-shared-secret"
    (tmp / "key").write_bytes(key)
    ckpt = tmp / "a.safetensors"
    save_checkpoint(ckpt, model(0).state_dict(), CheckpointMeta(ARCHITECTURE, NUM_CLASSES, version=1))
    nodes = [{"name": "segmentation", "executable": "segmentation",
              "parameters": {"checkpoint": str(ckpt), "input_height": SIZE[0], "input_width": SIZE[1],
                             "hmac_key": str(tmp / "key")}}]
    path = tmp / "g_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "refuse", "nodes": nodes}}))
    node = SpinningNode("refuse_test")
    pub = node.node.create_publisher(Checkpoint, "/checkpoints", LATCHED)
    with launched(path) as g:
        g.wait_for_line("Fast-SCNN", 60)
        wait_for(lambda: pub.get_subscription_count() > 0, 30, "the node's checkpoint subscription")
        yield g, pub, key
    node.close()


def _publish_and_expect(g, pub, msg, text):
    n = len(g.lines)
    pub.publish(msg)
    wait_for(lambda: any(text in line for line in g.lines[n:]), 30, f"'{text}' in\n{g.output}")


@pytest.mark.parametrize("case", ["architecture", "classes", "corrupt", "pickle", "unsigned", "wrong_key"])
def test_bad_checkpoints_are_refused(running_node, case):
    g, pub, key = running_node
    m = model(1)
    if case == "architecture":
        msg = checkpoint_msg(m, 10, key, architecture="deeplab_v3")
        expect = "refused, keeping version 1"
    elif case == "classes":
        msg = checkpoint_msg(m, 11, key, num_classes=21)
        expect = "refused, keeping version 1"
    elif case == "corrupt":
        msg = checkpoint_msg(m, 12, key)
        msg.weights[1000] ^= 0xFF
        expect = "refused, keeping version 1"
    elif case == "pickle":
        buf = io.BytesIO()
        torch.save(m.state_dict(), buf)
        msg = checkpoint_msg(m, 13, key, data=buf.getvalue())
        expect = "refused, keeping version 1"
    elif case == "unsigned":
        msg = checkpoint_msg(m, 14, None)
        expect = "refused, keeping version 1"
    else:
        msg = checkpoint_msg(m, 15, b"another key")
        expect = "HMAC signature mismatch"
    _publish_and_expect(g, pub, msg, expect)
    assert "swapped in" not in g.output


def test_a_signed_checkpoint_is_accepted(running_node):
    g, pub, key = running_node
    _publish_and_expect(g, pub, checkpoint_msg(model(2), 20, key), "swapped in checkpoint version 20")


def test_swap_policy_task_end_takes_only_a_tasks_final_weights(tmp_path):
    """swap_policy task_end (evaluations): an intermediate checkpoint (metric task_end 0) is not swapped
    in, a task's final one (task_end 1) is; interval (live) takes both."""
    ckpt = tmp_path / "a.safetensors"
    save_checkpoint(ckpt, model(0).state_dict(), CheckpointMeta(ARCHITECTURE, NUM_CLASSES, version=1))
    for policy in ("task_end", "interval"):
        nodes = [{"name": "segmentation", "executable": "segmentation",
                  "parameters": {"checkpoint": str(ckpt), "input_height": SIZE[0], "input_width": SIZE[1],
                                 "swap_policy": policy},
                  # a topic of its own: the module's other tests leave latched checkpoints on /checkpoints
                  "remappings": {"checkpoints": "/swap_policy_checkpoints"}}]
        path = tmp_path / f"{policy}_graph.yaml"
        path.write_text(yaml.safe_dump({"graph": {"name": "swap_policy", "nodes": nodes}}))
        node = SpinningNode(f"swap_policy_{policy}")
        pub = node.node.create_publisher(Checkpoint, "/swap_policy_checkpoints", LATCHED)
        try:
            with launched(path) as g:
                g.wait_for_line("Fast-SCNN", 60)
                wait_for(lambda: pub.get_subscription_count() > 0, 30, "the node's checkpoint subscription")
                step = checkpoint_msg(model(1), 2)
                step.metric_names, step.metric_values = ["train_loss", "task_end"], [0.5, 0.0]
                final = checkpoint_msg(model(2), 3)
                final.metric_names, final.metric_values = ["train_loss", "task_end"], [0.4, 1.0]
                if policy == "task_end":
                    _publish_and_expect(g, pub, step, "is an intermediate one; not swapped in")
                    assert "swapped in checkpoint version 2 (" not in g.output
                else:
                    _publish_and_expect(g, pub, step, "swapped in checkpoint version 2 (")
                _publish_and_expect(g, pub, final, "swapped in checkpoint version 3 (")
        finally:
            node.close()
