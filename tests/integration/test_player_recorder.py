"""Bag player and recorder as real nodes over DDS: convert -> play -> record reproduces every
message of the source (count, order, stamps, bytes), in lockstep and in real time; latched topics
stay latched; a killed recorder loses at most about a second; bad bags get clear errors."""
from __future__ import annotations

import os
import signal
import threading
import time

import pytest
import yaml
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from bag_fixtures import SEVEN_SCENES, write_random_bag
from clseg_core.io import converters as cv
from clseg_core.io.bag_tools import compare, info, repair
from clseg_msgs.msg import TaskEvent
from ros_helpers import COLOR, ROOT, SpinningNode, graph_file, launched, play_and_record

@pytest.fixture(scope="module")
def seven_scenes_bag(tmp_path_factory):
    if not SEVEN_SCENES.is_dir():
        pytest.skip(f"real recordings not found at {SEVEN_SCENES}")
    out = tmp_path_factory.mktemp("7s") / "seq-a"
    return cv.write_scenes(out, [cv.Scene("seq-a", lambda: cv.seven_scenes(SEVEN_SCENES / "seq-a"), 1)],
                           log=lambda m: None)


@pytest.mark.parametrize("lockstep, rate", [(True, 0.0), (False, 1.0)], ids=["lockstep-max-rate", "realtime"])
def test_seven_scenes_round_trip(tmp_path, seven_scenes_bag, lockstep, rate):
    out, log = play_and_record(tmp_path, seven_scenes_bag, lockstep, rate)
    diff = compare(seven_scenes_bag, out)
    assert diff.identical, diff.summary()
    assert diff.topics[COLOR].source == 50
    assert "/clock" in info(out).topics
    assert "0 ack timeouts" in log


def test_random_bag_lockstep_round_trip_sqlite3_source(tmp_path):
    bag = write_random_bag(tmp_path / "src", n=40, storage="sqlite3")
    out, _ = play_and_record(tmp_path, bag, lockstep=True, rate=0.0)
    diff = compare(bag, out)
    assert diff.identical, diff.summary()
    assert diff.topics["/ground_truth/labels"].copy == 40


def test_latched_topics_stay_latched(tmp_path):
    bag = write_random_bag(tmp_path / "src", n=300)  # 10 s
    events = []
    got = threading.Event()
    node = SpinningNode("late_subscriber")
    try:
        with launched(graph_file(tmp_path, {"bag": str(bag), "rate": 0.5, "start_delay": 0.0}, None)) as g:
            g.wait_for_line("playing", 60)
            time.sleep(2.0)  # the START event was published before this subscriber existed
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            node.node.create_subscription(TaskEvent, "/task_events", lambda m: (events.append(m), got.set()), latched)
            assert got.wait(20), f"no latched task event reached a late subscriber\n{g.output}"
            g.stop()
        assert events[0].task_id == 1 and events[0].event == TaskEvent.EVENT_START
    finally:
        node.close()


def test_killed_recorder_loses_at_most_about_a_second(tmp_path):
    bag = write_random_bag(tmp_path / "src", n=300, h=240, w=320)  # 10 s at 30 Hz, ~0.4 MB a frame
    out = tmp_path / "rec"
    g_file = graph_file(tmp_path, {"bag": str(bag), "rate": 1.0, "wait_for_subscribers": True, "start_delay": 0.5},
                        {"output": str(out), "flush_period": 1.0})
    with launched(g_file) as g:
        g.wait_for_line("playing", 60)
        rec_pid = g.pids()[0]
        # wait until the player is a few seconds in, then kill the recorder without warning
        deadline = time.monotonic() + 60
        while not (out.exists() and any(out.glob("*.mcap")) and next(out.glob("*.mcap")).stat().st_size > 5e6):
            assert time.monotonic() < deadline, g.output
            time.sleep(0.05)
        time.sleep(2.0)  # ~2.4 s of frames (~70) have been recorded by now
        os.kill(rec_pid, signal.SIGKILL)
        g.stop()
    assert not (out / "metadata.yaml").exists()  # it never got to close the bag
    fixed, n = repair(out)
    diff = compare(bag, fixed)
    color = diff.topics[COLOR]
    assert color.first_mismatch is None, diff.summary()  # what was recovered is exactly the source's start
    # ~70 frames were recorded before the kill; at most one flush period (1 s, 30 frames) may be lost
    assert color.copy >= 30 and n > 0, diff.summary()


def test_player_refuses_a_truncated_bag_with_a_clear_error(tmp_path):
    bag = write_random_bag(tmp_path / "src", n=10)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:2000])
    with launched(graph_file(tmp_path, {"bag": str(bag)}, None)) as g:
        code = g.wait(60)
    assert code == 1
    assert f"bag {bag} cannot be opened" in g.output and "./clseg bag repair" in g.output


def test_player_names_missing_topics(tmp_path):
    bag = write_random_bag(tmp_path / "src", n=3)
    with launched(graph_file(tmp_path, {"bag": str(bag), "topics": ["/nope"]}, None)) as g:
        code = g.wait(60)
    assert code == 1 and "has no topics ['/nope']" in g.output


def test_synthetic_scene_round_trip(tmp_path):
    from clseg_core.sim.sample import SceneSpec, synth_scenes
    bag = cv.write_scenes(tmp_path / "synth", synth_scenes([SceneSpec("target_dark", 7, 30, 1)], 160, 120),
                          log=lambda m: None)
    out, _ = play_and_record(tmp_path, bag, lockstep=True, rate=0.0)
    diff = compare(bag, out)
    assert diff.identical, diff.summary()
    assert diff.topics["/ground_truth/labels"].copy == 30


def test_recorder_counts_the_messages_it_lost(tmp_path):
    """A publisher that outruns a recorder with a one-message queue: every message is either in the
    bag or counted as lost (sequence gaps), in the bag's metadata and in a warning."""
    from rosbags.rosbag2 import Reader
    from std_msgs.msg import UInt8MultiArray

    out = tmp_path / "rec"
    nodes = [{"name": "recorder", "executable": "recorder", "params": [str(ROOT / "params" / "recorder.yaml")],
              "parameters": {"output": str(out), "topics": ["/burst"], "queue_depth": 1, "discovery_period": 0.1,
                             "compression": "zstd"}}]
    path = tmp_path / "rec_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "rec", "nodes": nodes}}))
    node = SpinningNode("burst_publisher")
    sent = 3000
    try:
        pub = node.node.create_publisher(UInt8MultiArray, "/burst", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        with launched(path) as g:
            g.wait_for_line("recording ['/burst']", 60)
            deadline = time.monotonic() + 30
            while pub.get_subscription_count() == 0:
                assert time.monotonic() < deadline, g.output
                time.sleep(0.05)
            time.sleep(0.5)
            payload = bytes(200_000)
            for _ in range(sent):
                pub.publish(UInt8MultiArray(data=payload))
            time.sleep(3.0)  # the last message arrives (reliable); trailing loss would not be a gap
            assert g.stop() == 0, g.output
    finally:
        node.close()
    reader = Reader(out)
    reader.open()
    received = sum(1 for _ in reader.messages())
    custom = reader.storage.metadata.custom or {}
    reader.close()
    lost = int(custom["clseg.lost./burst"])
    assert int(custom["clseg.received./burst"]) == received
    assert lost > 0, f"no loss provoked ({received} of {sent} received); the test needs a faster burst\n{g.output}"
    before_first = int(custom["clseg.first_sequence./burst"]) - 1  # sent before the first one that arrived
    assert received + lost + before_first == sent, (received, lost, before_first, g.output)
    assert "messages lost so far" in g.output and "LOST" in g.output
