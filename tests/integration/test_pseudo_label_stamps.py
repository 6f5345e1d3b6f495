"""The pseudo-label node matches frames, map updates and acks by stamp. Stamps repeat when a bag loops:
an old ack of a dropped frame (pose intake acks every frame that is not a keyframe) must not drop the
frame of the same stamp one loop later, while a fresh ack still does."""
from __future__ import annotations

import time

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import FrameAck, RGBDFrame
from clseg_nodes.conversions.core import T_to_pose, array_to_image, to_stamp
from clseg_nodes.conversions.map import update_msg


def _frame_msg(f) -> RGBDFrame:
    msg = RGBDFrame(frame_index=0, task_id=0, is_keyframe=True)
    msg.header.stamp = to_stamp(f.stamp_ns)
    msg.header.frame_id = "map"
    msg.color = array_to_image(f.color, "rgb8", msg.header)
    msg.depth = array_to_image(f.depth.astype(np.float32), "32FC1", msg.header)
    info = CameraInfo(header=msg.header, height=f.color.shape[0], width=f.color.shape[1])
    info.k = [float(x) for x in np.asarray(f.K, dtype=np.float64).ravel()]
    msg.camera_info = info
    msg.camera_to_map = T_to_pose(f.T_map_camera)
    return msg


def test_an_old_ack_of_the_same_stamp_does_not_drop_a_frame(monkeypatch):
    import rclpy
    from clseg_nodes import pseudo_label_node
    from clseg_nodes.pseudo_label_node import PseudoLabelNode
    monkeypatch.setattr(pseudo_label_node, "STAMP_MEMORY_S", 0.3)
    f = next(iter(generate_scene("source_a", 5, 1, 320, 240)))
    smap = SemanticMap()
    smap.integrate(f, labels=f.labels)
    header = Header(frame_id="map", stamp=to_stamp(f.stamp_ns))
    update = update_msg(smap.export_blocks(smap.blocks_touched_since(0)), header, 0, snapshot=False)
    not_a_keyframe = FrameAck(header=header, frame_index=0, node_name="/pose_intake", dropped=True,
                              reason="not a keyframe")
    rclpy.init(args=["--ros-args", "-p", "mode:=online"])
    try:
        node = PseudoLabelNode()
        try:
            node._on_ack(not_a_keyframe)            # a fresh ack: the frame that follows is dropped
            node._on_frame(_frame_msg(f))
            assert not node.pending and node.count == 0
            node._on_ack(not_a_keyframe)            # an ack of the loop before
            time.sleep(0.4)
            node._on_frame(_frame_msg(f))
            assert list(node.pending) == [f.stamp_ns]
            node._on_update(update)                 # its map update: the online label
            assert node.count == 1 and not node.pending
            node._on_update(update)                 # an update of the loop before ...
            time.sleep(0.4)
            node._on_frame(_frame_msg(f))           # ... does not label a frame early
            assert list(node.pending) == [f.stamp_ns] and node.count == 1
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()
