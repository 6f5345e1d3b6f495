"""The Foxglove bridge node over DDS and its WebSocket server: a real client (the `websockets`
library, speaking the SDK's foxglove.sdk.v1 WebSocket protocol as the Foxglove app does) subscribes to the
channels and receives exactly the Foxglove messages of what the graph published (images, pseudo labels,
the map cloud and the map mesh)."""
from __future__ import annotations

import json
import re
import struct
import time

import numpy as np
import pytest
import yaml
from rclpy.qos import QoSProfile
from websockets.sync.client import connect

from clseg_msgs.msg import PseudoLabel
from clseg_nodes.conversions import foxglove as fc
from clseg_core.common.nyu40 import PALETTE
from clseg_core.mapping.mesh import LabelledMesh
from clseg_nodes.conversions.core import ConversionError, array_to_image
from clseg_nodes.conversions.map import mesh_delete_marker, mesh_marker
from clseg_tools.foxglove_layout import LAYOUT_FILE, layout_json
from ros_helpers import SpinningNode, launched
from sensor_msgs.msg import Image, PointCloud2, PointField
from std_msgs.msg import Header
from visualization_msgs.msg import Marker


def _graph(tmp_path):
    path = tmp_path / "foxglove_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "foxglove_test", "nodes": [
        {"name": "foxglove_bridge", "executable": "foxglove_bridge",
         "parameters": {"port": 0, "max_image_rate": 0.0}}]}}))
    return path


def _messages():
    header = Header(frame_id="camera")
    header.stamp.sec, header.stamp.nanosec = 12, 345
    rng = np.random.default_rng(0)
    colour = array_to_image(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), "rgb8", header)
    labels = rng.integers(0, 41, (6, 8), dtype=np.uint8)
    pl = PseudoLabel(header=header, label=array_to_image(labels, "mono8", header),
                     confidence=array_to_image(rng.random((6, 8), dtype=np.float32), "32FC1", header))
    pts = np.zeros(5, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"), ("label", "<u4")])
    pts["x"], pts["rgb"], pts["label"] = np.arange(5), 0x102030, 7
    cloud = PointCloud2(header=Header(frame_id="map", stamp=header.stamp), height=1, width=5, point_step=20,
                        row_step=100, is_dense=True, fields=[
                            PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32 if i < 3 else PointField.UINT32,
                                       count=1) for i, n in enumerate(["x", "y", "z", "rgb", "label"])])
    cloud.data = pts.tobytes()
    mesh = mesh_marker(_square_pyramid(), Header(frame_id="map", stamp=header.stamp))
    expected = {"/camera/color/image_raw": fc.colour_image(colour).encode(),
                "/pseudo_labels": fc.label_image(pl.label).encode(),
                "/pseudo_labels/confidence": fc.confidence_image(pl.confidence).encode(),
                "/semantic_map/cloud": fc.map_cloud(cloud).encode(),
                "/semantic_map/mesh": fc.map_mesh(mesh).encode()}
    return colour, pl, cloud, mesh, expected


def _square_pyramid() -> LabelledMesh:
    """Five vertices (a floor square, label 2, and a cabinet apex, label 3), six triangles."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], np.float32)
    t = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], np.int32)
    return LabelledMesh(v, t, np.zeros_like(v), np.array([2, 2, 2, 2, 3], np.uint8), len(t))


def test_a_websocket_client_receives_the_graph_as_foxglove_messages(tmp_path):
    colour, pl, cloud, mesh, expected = _messages()
    probe = SpinningNode("foxglove_probe")
    pubs = {"image": probe.node.create_publisher(Image, "/color/image_raw", QoSProfile(depth=2)),
            "pl": probe.node.create_publisher(PseudoLabel, "/pseudo_labels", QoSProfile(depth=2)),
            "cloud": probe.node.create_publisher(PointCloud2, "/semantic_map/cloud", QoSProfile(depth=2)),
            "mesh": probe.node.create_publisher(Marker, "/semantic_map/mesh", QoSProfile(depth=2))}
    try:
        with launched(_graph(tmp_path)) as g:
            g.wait_for_line("Foxglove WebSocket server on ws://", 60)
            port = int(re.search(r"ws://127\.0\.0\.1:(\d+)", g.output).group(1))
            with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
                channels: dict[int, str] = {}
                deadline = time.monotonic() + 20
                while set(expected) - set(channels.values()) and time.monotonic() < deadline:
                    msg = ws.recv(timeout=10)
                    if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                        channels.update({c["id"]: c["topic"] for c in json.loads(msg)["channels"]})
                assert set(expected) <= set(channels.values()), channels
                assert {"/segmentation/labels", "/segmentation/overlay"} <= set(channels.values())
                subs = {i + 1: cid for i, cid in enumerate(cid for cid, t in channels.items() if t in expected)}
                ws.send(json.dumps({"op": "subscribe",
                                    "subscriptions": [{"id": sid, "channelId": cid} for sid, cid in subs.items()]}))
                received: dict[str, tuple[int, bytes]] = {}
                deadline = time.monotonic() + 60
                while len(received) < len(expected) and time.monotonic() < deadline:
                    pubs["image"].publish(colour)
                    pubs["pl"].publish(pl)
                    pubs["cloud"].publish(cloud)
                    pubs["mesh"].publish(mesh)
                    try:
                        msg = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(msg, bytes) and msg[0] == 1:   # opcode 1: message data
                        sid, log_time = struct.unpack_from("<IQ", msg, 1)
                        received[channels[subs[sid]]] = (log_time, msg[13:])
        for topic, payload in expected.items():
            assert topic in received, (topic, sorted(received), g.output[-3000:])
            log_time, data = received[topic]
            assert log_time == 12 * 10**9 + 345
            assert data == payload, topic
    finally:
        probe.close()


def test_conversions_colour_labels_with_the_palette_and_unpack_the_cloud_colours():
    colour, pl, cloud, _, _ = _messages()
    labels = np.frombuffer(bytes(pl.label.data), np.uint8).reshape(6, 8)
    assert np.array_equal(fc.label_colours(pl.label), PALETTE[labels])
    pts = fc.cloud_points(cloud)
    assert (pts["red"] == 0x10).all() and (pts["green"] == 0x20).all() and (pts["blue"] == 0x30).all()
    assert (pts["alpha"] == 255).all() and np.array_equal(pts["x"], np.arange(5)) and (pts["label"] == 7).all()
    bgr = array_to_image(np.zeros((2, 2, 3), np.uint8), "bgr8", colour.header)
    assert fc.colour_image(bgr).encode()   # bgr8 is accepted (converted)
    with pytest.raises(ConversionError, match="not mono8"):
        fc.label_colours(colour)
    bad = PointCloud2(fields=cloud.fields[:3], point_step=12)
    with pytest.raises(ConversionError, match="not the mapper's"):
        fc.cloud_points(bad)


def _scene_update(data: bytes):
    """A foxglove.SceneUpdate decoded with protobuf from the schema the SDK advertises."""
    from foxglove.messages import SceneUpdate
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(SceneUpdate.get_schema().data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate")).FromString(data)


def test_the_mesh_marker_becomes_an_indexed_triangle_list_with_palette_colours():
    pyramid = _square_pyramid()
    header = Header(frame_id="map")
    header.stamp.sec = 7
    marker = mesh_marker(pyramid, header)
    assert len(marker.points) == len(marker.colors) == 18           # one point and one colour per corner
    vertices, colours, indices = fc.mesh_arrays(marker)
    # The corners that share a vertex are one vertex again, in the order of their first corner.
    order = [0, 2, 1, 3, 4]
    np.testing.assert_array_equal(vertices, pyramid.vertices[order])
    np.testing.assert_allclose(colours[:, :3] * 255, pyramid.colors[order], rtol=0, atol=1e-4)   # float32 in the message
    np.testing.assert_array_equal(vertices[indices].reshape(-1, 3, 3), pyramid.vertices[pyramid.triangles])

    update = _scene_update(fc.map_mesh(marker).encode())
    assert len(update.entities) == 1 and not update.deletions
    entity = update.entities[0]
    assert (entity.id, entity.frame_id, entity.timestamp.seconds) == ("semantic_map/0", "map", 7)
    assert len(entity.triangles) == 1
    tl = entity.triangles[0]
    np.testing.assert_array_equal([(p.x, p.y, p.z) for p in tl.points], pyramid.vertices[order])
    np.testing.assert_allclose([(c.r * 255, c.g * 255, c.b * 255, c.a) for c in tl.colors],
                               np.c_[pyramid.colors[order], np.ones(5)], rtol=0, atol=1e-4)
    np.testing.assert_array_equal(tl.indices, indices)
    assert tl.pose.orientation.w == 1.0

    # A scaled marker scales its points (as RViz does); one without per-point colours keeps its one colour.
    marker.scale.x = 2.0
    marker.colors = []
    scaled, none, _ = fc.mesh_arrays(marker)
    np.testing.assert_array_equal(scaled[:, 0], 2 * pyramid.vertices[order, 0])
    assert len(none) == 0
    tl = _scene_update(fc.map_mesh(marker).encode()).entities[0].triangles[0]
    assert not tl.colors and (tl.color.r, tl.color.a) == (1.0, 1.0)
    deletion = _scene_update(fc.map_mesh(mesh_delete_marker(header)).encode())
    assert not deletion.entities and [d.id for d in deletion.deletions] == ["semantic_map/0"]
    bad = mesh_marker(pyramid, header)
    bad.points = bad.points[:-1]
    with pytest.raises(ConversionError, match="3 points per triangle"):
        fc.map_mesh(bad)
    with pytest.raises(ConversionError, match="not TRIANGLE_LIST"):
        fc.map_mesh(Marker(type=Marker.LINE_LIST))


def test_the_shipped_layout_is_the_generated_one():
    assert LAYOUT_FILE.read_text() == layout_json(), "run python -m clseg_tools.foxglove_layout"
    panels = json.dumps(json.loads(LAYOUT_FILE.read_text()))
    for topic in ("/camera/color/image_raw", "/segmentation/labels", "/pseudo_labels", "/semantic_map/cloud",
                  "/semantic_map/mesh"):
        assert topic in panels
