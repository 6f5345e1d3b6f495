"""pose_intake over DDS: player -> pose_intake -> recorder in lockstep. Every good frame becomes one
RGBDFrame with the pose from tf; malformed frames are dropped with a reason and acknowledged so
that the lockstep player goes on."""
from __future__ import annotations

import numpy as np
import yaml

from bag_fixtures import random_frames
from clseg_core.io.bag_io import FrameBagWriter, image_msg, typestore
from clseg_core.io.bag_tools import info
from clseg_core.common.geometry import pose_to_matrix
from clseg_core.common.memory_trace import ENV as MEMORY_TRACE_ENV
from clseg_core.common.run_events import ENV as EVENTS_ENV
from clseg_core.common.run_events import read_events
from ros_helpers import ROOT, launched


def graph(tmp_path, bag, out, env=None):
    nodes = [
        {"name": "recorder", "executable": "recorder", "required": False,
         "parameters": {"output": str(out), "topics": ["/frames"], "ack_topic": "/frames", "discovery_period": 0.2}},
        {"name": "pose_intake", "executable": "pose_intake", "params": [str(ROOT / "params" / "pose_intake.yaml")],
         "parameters": {"with_prediction": False, "report_period": 0.5},
         "env": {EVENTS_ENV: str(tmp_path / "events.jsonl"), **(env or {})},
         "remappings": {"color/image_raw": "/camera/color/image_raw", "depth/image_raw": "/camera/depth/image_raw",
                        "color/camera_info": "/camera/color/camera_info"}},
        {"name": "player", "executable": "player", "env": {EVENTS_ENV: str(tmp_path / "events.jsonl")},
         # wait_for_nodes, not a fixed delay: the first frame's camera messages are volatile, so a pose
         # intake still starting when they go out would never see them
         "parameters": {"bag": str(bag), "rate": 0.0, "lockstep": True, "lockstep_nodes": ["recorder"],
                        "lockstep_timeout": 10.0, "start_delay": 0.5, "wait_for_nodes": ["pose_intake", "recorder"]}},
    ]
    path = tmp_path / "intake_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "intake", "use_sim_time": True, "nodes": nodes}}))
    return path


def run_graph(tmp_path, bag, env=None):
    out = tmp_path / "frames_out"
    with launched(graph(tmp_path, bag, out, env)) as g:
        code = g.wait(300)
    assert code == 0, g.output
    return out, g.output


def recorded_frames(out):
    ts = typestore()
    from clseg_core.io.bag_io import open_reader
    r = open_reader(out)
    try:
        return [ts.deserialize_cdr(raw, c.msgtype) for c, _t, raw in r.messages()]
    finally:
        r.close()


def test_every_frame_is_bundled_with_its_pose(tmp_path):
    src = list(random_frames(15))
    bag = tmp_path / "src"
    with FrameBagWriter(bag) as w:
        for f in src:
            w.write_frame(f)
    out, log = run_graph(tmp_path, bag)
    frames = recorded_frames(out)
    assert len(frames) == 15, log
    assert "0 ack timeouts" in log
    for i, (m, f) in enumerate(zip(frames, src)):
        assert m.frame_index == i and m.is_keyframe
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == f.stamp_ns
        p, q = m.camera_to_map.position, m.camera_to_map.orientation
        T = pose_to_matrix(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
        np.testing.assert_allclose(T, f.T_map_camera, atol=1e-9)
        assert (m.color.width, m.color.height, m.depth.encoding) == (64, 48, "16UC1")
    # the frame sync's high-water mark, as a run event each time it rose: lockstep holds few messages
    marks = read_events(tmp_path / "events.jsonl", "sync_high_water")
    assert marks, log
    held = marks[-1]["messages"]
    assert set(held) == {"color", "depth", "info"} and all(1 <= n <= 30 for n in held.values()), marks
    # the player's progress (what ./clseg eval's bar shows): every 5 % of the bag's time span, up to 100
    played = [e["percent"] for e in read_events(tmp_path / "events.jsonl", "progress")]
    assert played == sorted(set(played)) and played[-1] == 100 and all(p % 5 == 0 for p in played), played


def test_a_node_traces_its_python_memory_where_asked(tmp_path):
    """CLSEG_TRACE_MEMORY (bench soak --trace-memory): the node runtime emits memory_trace events, the
    first without growth, the later ones with the source lines that grew since the first; on the steady
    clock, not the bag's (use_sim_time: its 15 frames span 0.5 s, which would give two or three events)."""
    bag = tmp_path / "src"
    with FrameBagWriter(bag) as w:
        for f in random_frames(15):
            w.write_frame(f)
    out, log = run_graph(tmp_path, bag, env={MEMORY_TRACE_ENV: "0.2"})
    assert "tracing Python memory" in log
    trace = [e for e in read_events(tmp_path / "events.jsonl", "memory_trace") if e["node"] == "pose_intake"]
    assert len(trace) >= 8, [e["t"] for e in trace]
    gaps = np.diff([e["t"] for e in trace])
    assert np.median(gaps) < 0.4, gaps
    assert trace[0]["growth"] == [] and all(e["growth"] for e in trace[1:]), trace
    for e in trace:
        assert 0 < e["traced_mb"] <= e["peak_mb"] and e["rss_mb"] > e["traced_mb"], e
    assert all(":" in line["where"] and line["mb"] >= 0 for e in trace[1:] for line in e["growth"]), trace
    assert len(recorded_frames(out)) == 15, log


def test_malformed_frames_are_dropped_with_reasons_and_acknowledged(tmp_path):
    bag = tmp_path / "src"
    src = list(random_frames(8))
    with FrameBagWriter(bag) as w:
        for f in src:
            w.write_frame(f)
    # Re-write two frames' depth into a broken copy: wrong size (frame 2) and wrong encoding (frame 5).
    from clseg_core.io.bag_io import open_reader
    from rosbags.rosbag2 import StoragePlugin, Writer
    broken = tmp_path / "broken"
    ts = typestore()
    r = open_reader(bag)
    w = Writer(broken, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    conns = {}
    depth_i = 0
    for c, t, raw in r.messages():
        if c.topic not in conns:
            conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=ts, offered_qos_profiles=c.qos)
        if c.topic == "/camera/depth/image_raw":
            if depth_i == 2:
                raw = ts.serialize_cdr(image_msg(np.zeros((24, 32), np.uint16), "16UC1", t), c.msgtype)
            elif depth_i == 5:
                raw = ts.serialize_cdr(image_msg(np.zeros((48, 64), np.uint8), "mono8", t), c.msgtype)
            depth_i += 1
        w.write(conns[c.topic], t, raw)
    w.close()
    r.close()
    out, log = run_graph(tmp_path, broken)
    frames = recorded_frames(out)
    assert [m.frame_index for m in frames] == list(range(6)), log
    assert "is not registered to colour 64x48" in log
    assert "depth encoding 'mono8' is not REP 118" in log
    assert "0 ack timeouts" in log  # dropped frames were acknowledged, the player never waited


def test_a_recording_without_poses_gets_estimated_odometry_poses(tmp_path):
    """No tf and no pose topic in the bag: pose_intake falls back to RGB-D odometry, says the poses
    are estimated, and its trajectory (relative to the first frame) follows the true one."""
    from clseg_core.sim.synth import generate_scene
    src = list(generate_scene("source_a", 0, 12, 320, 240))
    bag = tmp_path / "src"
    with FrameBagWriter(bag) as w:
        for f in src:
            w.write_frame(f, with_pose=False)
    assert "/tf" not in info(bag).topics and "/camera/pose" not in info(bag).topics
    out, log = run_graph(tmp_path, bag)
    frames = sorted(recorded_frames(out), key=lambda m: m.frame_index)
    assert "ESTIMATED by RGB-D odometry" in log
    assert len(frames) == len(src), log
    T0 = np.linalg.inv(src[0].T_map_camera)
    errors = []
    for m, f in zip(frames, src):
        p, q = m.camera_to_map.position, m.camera_to_map.orientation
        T = pose_to_matrix(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
        errors.append(np.linalg.norm(T[:3, 3] - (T0 @ f.T_map_camera)[:3, 3]))
    path = sum(np.linalg.norm(a.T_map_camera[:3, 3] - b.T_map_camera[:3, 3]) for a, b in zip(src, src[1:]))
    assert errors[0] < 1e-9 and path > 0.1
    assert max(errors) < 0.03, (errors, path)


def test_a_looping_bag_resets_sync_and_keeps_frames_coming(tmp_path):
    """The player loops (stamps jump back to the start): the intake says so, resets, and goes on
    pairing frames instead of dropping everything as out of order."""
    from ros_helpers import wait_for
    from bag_fixtures import write_random_bag
    bag = write_random_bag(tmp_path / "src", n=10)
    out = tmp_path / "frames_out"
    path = graph(tmp_path, bag, out)
    doc = yaml.safe_load(path.read_text())
    for n in doc["graph"]["nodes"]:
        if n["name"] == "player":
            n["parameters"].update(loop=True, lockstep_timeout=2.0, required=None)
            n["parameters"].pop("required")
            n["required"] = False
    path.write_text(yaml.safe_dump(doc))
    with launched(path) as g:
        wait_for(lambda: sum("time jumped back" in ln for ln in g.lines) >= 2, 120, "two loops of the bag")
        g.stop()
    assert g.proc.returncode in (0, 1)
    frames = recorded_frames(out)
    assert len(frames) >= 25, (len(frames), g.output[-3000:])  # 10 per pass, three passes begun
    assert "ack timeouts" not in g.output or "0 ack timeouts" in g.output


def test_drop_counts_stay_few_however_long_the_node_runs():
    """Dropped frames are counted by a fixed reason and acknowledged with their own detail: a detail with a
    stamp in it (a tf gap) once made a new count per frame, which grew the node's memory and its report
    without bound on a robot whose tf lags."""
    import rclpy
    from sensor_msgs.msg import Image
    from clseg_nodes.pose_intake_node import PoseIntakeNode
    rclpy.init(args=[])       # the node is built on the default context
    try:
        node = PoseIntakeNode()
        try:
            for i in range(500):
                node._drop(Image(), "no pose in tf", f"map -> camera at {i} ns is 50.0 ms after the newest transform")
            assert dict(node.sync.dropped) == {"no pose in tf": 500}
            assert node.drop_details == {"no pose in tf": "map -> camera at 499 ns is 50.0 ms after the newest transform"}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()
