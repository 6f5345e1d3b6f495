"""The mapper and task boundaries over DDS: a task's start event clears the map; frames of the task
before that were still in flight (overtaken by the event) are dropped, not a switch back that would
clear the new task's map again."""
from __future__ import annotations

import yaml

from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import FrameAck, MapBlockUpdate, RGBDFrame, TaskEvent
from clseg_nodes.qos import LATCHED, pipeline
from ros_helpers import ROOT, SpinningNode, launched, rgbd_frame_msg, wait_for


def test_a_frame_overtaken_by_the_next_tasks_start_is_dropped_not_a_switch_back(tmp_path):
    frames = list(generate_scene("source_a", 4, 6, 80, 60))
    nodes = [{"name": "mapper", "executable": "mapper", "params": [str(ROOT / "params" / "mapper.yaml")],
              "parameters": {"use_ground_truth": True}}]
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "mapper_tasks", "nodes": nodes}}))
    node = SpinningNode("mapper_tasks_test")
    n = node.node
    updates: list[MapBlockUpdate] = []
    acks: list[FrameAck] = []
    n.create_subscription(MapBlockUpdate, "/map_updates", updates.append, pipeline(200))
    n.create_subscription(FrameAck, "/frame_acks", acks.append, pipeline(100))
    pub_frames = n.create_publisher(RGBDFrame, "/frames", pipeline(50))
    pub_task = n.create_publisher(TaskEvent, "/task_events", LATCHED)
    try:
        with launched(path) as g:
            wait_for(lambda: pub_frames.get_subscription_count() > 0 and pub_task.get_subscription_count() > 0, 60,
                     "the mapper's subscriptions")
            pub_task.publish(TaskEvent(task_id=1, task_name="a", event=TaskEvent.EVENT_START))
            for i in range(3):
                pub_frames.publish(rgbd_frame_msg(frames[i], i, 1))
            wait_for(lambda: sum(not u.is_snapshot for u in updates) == 3, 60, "three map updates of task 1")
            pub_task.publish(TaskEvent(task_id=2, task_name="b", event=TaskEvent.EVENT_START))
            wait_for(lambda: any(u.is_snapshot and u.task_id == 2 for u in updates), 30, "the map cleared for task 2")
            pub_frames.publish(rgbd_frame_msg(frames[3], 3, 1))      # in flight when task 2 started
            pub_frames.publish(rgbd_frame_msg(frames[4], 4, 2))
            wait_for(lambda: any(u.task_id == 2 and not u.is_snapshot for u in updates), 30, "task 2's first update")
            wait_for(lambda: any(a.dropped and a.frame_index == 3 for a in acks), 30, "frame 3 dropped")
            log = g.output
    finally:
        node.close()
    assert "after task 2 started: dropped" in log, log
    after_start = log[log.index("task 2 ('b') started"):]
    assert "frames of task 1 arrive" not in after_start, log    # no switch back to task 1
    after = [u for u in updates if u.task_id == 2 and not u.is_snapshot]
    assert after and after[0].map_version == 1, [(u.task_id, u.map_version, u.is_snapshot) for u in updates]
