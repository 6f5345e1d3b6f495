"""The pseudo-label node matches frames, map updates and acks by stamp. Stamps repeat when a bag loops:
an old ack of a dropped frame (pose intake acks every frame that is not a keyframe) must not drop the
frame of the same stamp one loop later, while a fresh ack still does."""
from __future__ import annotations

import time

from std_msgs.msg import Header

from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import FrameAck
from clseg_nodes.conversions.core import to_stamp
from clseg_nodes.conversions.map import update_msg
from ros_helpers import rgbd_frame_msg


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
            node._on_frame(rgbd_frame_msg(f))
            assert not node.pending and node.count == 0
            node._on_ack(not_a_keyframe)            # an ack of the loop before
            time.sleep(0.4)
            node._on_frame(rgbd_frame_msg(f))
            assert list(node.pending) == [f.stamp_ns]
            node._on_update(update)                 # its map update: the online label
            assert node.count == 1 and not node.pending
            node._on_update(update)                 # an update of the loop before ...
            time.sleep(0.4)
            node._on_frame(rgbd_frame_msg(f))           # ... does not label a frame early
            assert list(node.pending) == [f.stamp_ns] and node.count == 1
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()
