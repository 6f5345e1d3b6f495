"""kill -9 of a node mid-run: the launcher names it and, with `respawn`, starts it again; the mapper
goes on with its autosaved map, a restarted pseudo-label node gets the whole map as a snapshot, and a
trainer killed while training trains the task again from its persisted samples."""
from __future__ import annotations

import os
import re
import signal
import time

import yaml

from clseg_core.io import converters as cv
from clseg_core.io.bag_io import open_reader, typestore
from clseg_core.sim.sample import SceneSpec, synth_scenes
from clseg_msgs.msg import Checkpoint, FrameMeta, RGBDFrame, TaskEvent
from rclpy.qos import QoSProfile
from ros_helpers import CAMERA_REMAPS, ROOT, SpinningNode, launched, wait_for
from integration.test_trainer_node import LATCHED, _graph, _send_task, frames  # noqa: F401 - frames is a fixture
from clseg_nodes.qos import pipeline


def _pid(g, name: str) -> int:
    """The pid of the latest start of node `name` (the launcher prints one line per start)."""
    lines = [ln for ln in g.lines if ln.startswith(f"[launch] started /{name} ")]
    found = re.search(r"pid (\d+)", lines[-1])
    assert found, lines[-1]
    return int(found.group(1))


def test_mapper_and_pseudo_labels_come_back_with_their_map(tmp_path):
    bag = cv.write_scenes(tmp_path / "src", synth_scenes([SceneSpec("source_a", 21, 300, 1)], 160, 120),
                          log=lambda m: None)
    out, maps = tmp_path / "labels", tmp_path / "maps"
    mp = str(ROOT / "params" / "mapper.yaml")
    nodes = [
        {"name": "recorder", "executable": "recorder", "required": False,
         "parameters": {"output": str(out), "topics": ["/pseudo_labels"], "discovery_period": 0.2}},
        {"name": "pose_intake", "executable": "pose_intake", "remappings": CAMERA_REMAPS,
         "parameters": {"with_prediction": False, "with_ground_truth": True, "with_frame_meta": True}},
        {"name": "mapper", "executable": "mapper", "params": [mp], "respawn": True, "respawn_delay": 0.5,
         "parameters": {"use_ground_truth": True, "autosave_period": 0.3, "resume": True, "save_dir": str(maps)}},
        {"name": "pseudo_labels", "executable": "pseudo_labels", "params": [mp], "respawn": True,
         "respawn_delay": 0.5, "parameters": {"mode": "online"}},
        # Lockstep on the pseudo labels (the last node of the chain; the mapper acknowledges only the frames
        # it rejects): while the mapper or the pseudo-label node is down (a respawn took 17 s on a loaded
        # machine, longer than the 20 s the bag had left) the player publishes at most one frame per
        # lockstep_timeout, so the bag cannot run out before the node is back and labels frames again.
        {"name": "player", "executable": "player",
         "parameters": {"bag": str(bag), "rate": 0.5, "start_delay": 2.0,
                        "wait_for_nodes": ["recorder", "pose_intake", "mapper", "pseudo_labels"],
                        "lockstep": True, "lockstep_nodes": ["pseudo_labels"], "lockstep_timeout": 5.0}},
    ]
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "crash", "use_sim_time": True, "nodes": nodes}}))
    with launched(path) as g:
        g.wait_for_line("[player", 120)
        wait_for(lambda: (maps / "autosave.npz").exists(), 60, lambda: f"the mapper's first autosave\n{g.output}")
        time.sleep(1.0)
        os.kill(_pid(g, "mapper"), signal.SIGKILL)
        g.wait_for_line("node /mapper exited with code -9 (killed by SIGKILL); respawning", 30)
        g.wait_for_line("resumed the map of task 1", 120)
        resumed_at = int(re.search(r"resumed the map of task 1 .*version (\d+)", g.output).group(1))
        os.kill(_pid(g, "pseudo_labels"), signal.SIGKILL)
        g.wait_for_line("node /pseudo_labels exited with code -9", 30)
        g.wait_for_line("a new map_updates subscriber: sent a snapshot", 120)
        code = g.wait(240)  # the player ends the graph (required) at the end of the bag
    assert code == 0, g.output
    assert resumed_at > 0
    ts = typestore()
    with open_reader(out) as reader:
        labels = [ts.deserialize_cdr(raw, c.msgtype) for c, _t, raw in reader.messages()]
    versions = [int(m.map_version) for m in labels]
    # the map went on from where the autosave left it (not from an empty map): labels were made from
    # map versions beyond the resumed one, and every label after the restart saw at least that map
    assert any(v > resumed_at for v in versions), (resumed_at, versions, g.output[-6000:])
    after = versions[next(i for i, v in enumerate(versions) if v > resumed_at):]
    assert after and min(after) >= resumed_at, versions
    assert max(m.labelled_ratio for m in labels[-10:]) > 0.5, [m.labelled_ratio for m in labels[-10:]]


def test_trainer_killed_while_training_trains_the_task_again(tmp_path, frames):  # noqa: F811
    out = tmp_path / "trainer"
    path = _graph(tmp_path, out, {"budget_steps": 400})
    graph = yaml.safe_load(path.read_text())
    for n in graph["graph"]["nodes"]:
        if n["name"] == "trainer":
            n.update(respawn=True, respawn_delay=0.5)
    path.write_text(yaml.safe_dump(graph))
    node = SpinningNode("crash_trainer_test")
    got: list[Checkpoint] = []
    n = node.node
    n.create_subscription(Checkpoint, "/checkpoints", got.append, LATCHED)
    pub_frames = n.create_publisher(RGBDFrame, "/frames/colour", pipeline(50))
    pub_meta = n.create_publisher(FrameMeta, "/frame_meta", QoSProfile(depth=50))
    pub_task = n.create_publisher(TaskEvent, "/task_events", LATCHED)
    try:
        with launched(path) as g:
            g.wait_for_line("replay trainer:", 90)
            wait_for(lambda: pub_frames.get_subscription_count() > 0, 30, "the trainer's subscriptions")
            _send_task(pub_task, pub_meta, pub_frames, frames)
            g.wait_for_line("task 1: training on 8 samples", 120)
            time.sleep(1.0)
            assert "task 1 trained" not in g.output, "training finished before the kill; raise budget_steps"
            assert (out / "pending" / "task_01" / "index.json").exists()
            os.kill(_pid(g, "trainer"), signal.SIGKILL)
            g.wait_for_line("node /trainer exited with code -9 (killed by SIGKILL); respawning", 30)
            g.wait_for_line("task 1: 8 samples persisted before a restart", 120)
            g.wait_for_line("task 1 trained", 240)
            wait_for(lambda: got and got[-1].task_id == 1, 30, "the task's checkpoint")
        assert (out / "task_01.safetensors").exists() and not (out / "pending" / "task_01").exists()
    finally:
        node.close()
