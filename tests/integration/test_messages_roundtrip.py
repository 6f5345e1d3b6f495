"""Every clseg_msgs message, filled field by field with random data, goes from this process through
a relay node in another process (started by the launcher) and back, over DDS, byte for byte."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

import clseg_msgs.msg as cm
from msg_fill import fill
from ros_helpers import SpinningNode, launched, wait_for

ROOT = Path(__file__).resolve().parents[2]
MESSAGES = sorted(p.stem for p in (ROOT / "clseg_msgs" / "msg").glob("*.msg"))
H, W, K = 480, 640, 3


def big_message(name: str, rng: np.random.Generator):
    """A message with realistic large payloads where the message carries images or probabilities."""
    msg = fill(getattr(cm, name)(), rng)
    if name == "ClassProbabilities":
        fill_probabilities(msg, rng)
    elif name == "RGBDFrame":
        fill_probabilities(msg.prediction, rng)
        msg.color.data = rng.integers(0, 256, H * W * 3, dtype=np.uint8)
        msg.depth.data = rng.integers(0, 256, H * W * 2, dtype=np.uint8)
    elif name == "PseudoLabel":
        fill_probabilities(msg.top_k, rng)
        msg.label.data = rng.integers(0, 41, H * W, dtype=np.uint8)
    elif name == "Checkpoint":
        msg.weights = rng.integers(0, 256, 2_500_000, dtype=np.uint8)
    elif name == "MapBlockUpdate":
        n, r3, c = 20, 8 ** 3, 41
        msg.block_keys = rng.integers(-100, 100, 3 * n, dtype=np.int32)
        msg.tsdf = rng.normal(size=n * r3).astype(np.float32)
        msg.weight = rng.normal(size=n * r3).astype(np.float32)
        msg.label_voxels = rng.integers(0, n * r3, 2000, dtype=np.uint32)
        msg.class_log_probs = rng.normal(size=2000 * c).astype(np.float32)
    return msg


def fill_probabilities(msg: cm.ClassProbabilities, rng: np.random.Generator) -> None:
    msg.height, msg.width, msg.k, msg.num_classes = H, W, K, 41
    msg.class_ids = rng.integers(0, 41, K * H * W, dtype=np.uint8)
    msg.probabilities = rng.integers(0, 65536, K * H * W, dtype=np.uint16)


@pytest.fixture(scope="module")
def relays(tmp_path_factory):
    """One relay node per message type, all in one launched graph: /rt/<Name>/in -> /rt/<Name>/out."""
    graph = {"graph": {"name": "roundtrip", "nodes": [
        {"name": f"relay_{name.lower()}", "executable": "relay",
         "parameters": {"message_type": f"clseg_msgs/msg/{name}", "report_period": 0.0},
         "remappings": {"input": f"/rt/{name}/in", "output": f"/rt/{name}/out"}} for name in MESSAGES]}}
    path = tmp_path_factory.mktemp("graph") / "roundtrip_graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    with launched(path) as g:
        for name in MESSAGES:
            g.wait_for_line(f"relaying clseg_msgs/msg/{name}", timeout=60)
        yield g
    assert g.proc.returncode == 0, g.output


@pytest.fixture(scope="module")
def test_node():
    node = SpinningNode("roundtrip_test")
    yield node
    node.close()


def test_every_message_is_covered():
    assert len(MESSAGES) >= 9 and "ClassProbabilities" in MESSAGES


@pytest.mark.parametrize("name", MESSAGES)
def test_roundtrip(name, relays, test_node):
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    msg_type = getattr(cm, name)
    sent = [big_message(name, rng) for _ in range(3)]
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    received: list[bytes] = []
    done = threading.Event()

    def on_raw(raw: bytes) -> None:
        received.append(raw)
        if len(received) == len(sent):
            done.set()

    node = test_node.node
    sub = node.create_subscription(msg_type, f"/rt/{name}/out", on_raw, qos, raw=True)
    pub = node.create_publisher(msg_type, f"/rt/{name}/in", qos)
    try:
        wait_for(lambda: pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0, 30,
                 f"the relay of {name} to be discovered")
        # Serialise once and publish the bytes: CDR padding is not defined, so a second
        # serialisation of the same message may differ in its padding bytes.
        wire = [serialize_message(m) for m in sent]
        # Discovery is complete only once a message has made it there and back: warm up first.
        for _ in range(60):
            pub.publish(wire[0])
            time.sleep(0.5)
            if received:
                break
        assert received, f"no {name} message came back within 30 s"
        time.sleep(0.5)  # let any duplicate warm-up messages arrive before counting
        received.clear()
        done.clear()
        for raw in wire:
            pub.publish(raw)
        assert done.wait(30), f"{len(received)} of {len(sent)} {name} messages came back"
        for m, raw_out, raw_in in zip(sent, received, wire):
            # DDS pads the payload to a multiple of 4 bytes; everything else must be identical.
            pad = len(raw_out) - len(raw_in)
            assert 0 <= pad < 4 and raw_out[:len(raw_in)] == raw_in and not any(raw_out[len(raw_in):]), \
                f"{name}: bytes changed in transit ({len(raw_in)} -> {len(raw_out)} bytes)"
            assert deserialize_message(raw_out, msg_type) == m
    finally:
        node.destroy_publisher(pub)
        node.destroy_subscription(sub)
