"""The mapper's labelled mesh over DDS: after it integrated frames, a subscriber of semantic_map/mesh
receives a TRIANGLE_LIST Marker with one point and one palette colour per triangle corner, within the
triangle budget, the mesh the same frames make in a SemanticMap of our own; clearing the map sends
the DELETE marker."""
from __future__ import annotations

import numpy as np
import yaml
from rclpy.qos import QoSProfile
from visualization_msgs.msg import Marker

from clseg_core.common.nyu40 import PALETTE
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.sim.synth import generate_scene
from clseg_msgs.msg import MapBlockUpdate, RGBDFrame
from clseg_msgs.srv import ResetMap
from clseg_nodes.params.mapper import PARAMS
from clseg_nodes.params.semantic_map import map_kwargs
from clseg_nodes.qos import pipeline
from ros_helpers import ROOT, SpinningNode, launched, rgbd_frame_msg, wait_for

MAX_TRIANGLES = 1500


def test_the_mapper_publishes_its_labelled_mesh_as_a_marker(tmp_path):
    frames = list(generate_scene("source_a", 4, 8, 160, 120))
    mapper_yaml = ROOT / "params" / "mapper.yaml"
    nodes = [{"name": "mapper", "executable": "mapper", "params": [str(mapper_yaml)],
              "parameters": {"use_ground_truth": True, "mesh_period": 0.5, "mesh_max_triangles": MAX_TRIANGLES}}]
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "mapper_mesh", "nodes": nodes}}))
    node = SpinningNode("mapper_mesh_test")
    n = node.node
    updates: list[MapBlockUpdate] = []
    markers: list[Marker] = []
    n.create_subscription(MapBlockUpdate, "/map_updates", updates.append, pipeline(200))
    n.create_subscription(Marker, "/semantic_map/mesh", markers.append, QoSProfile(depth=5))
    pub_frames = n.create_publisher(RGBDFrame, "/frames", pipeline(50))
    reset = n.create_client(ResetMap, "/mapper/reset_map")
    try:
        with launched(path) as g:
            wait_for(lambda: pub_frames.get_subscription_count() > 0, 60, "the mapper's frame subscription")
            for i, f in enumerate(frames):
                pub_frames.publish(rgbd_frame_msg(f, i, 1))
            wait_for(lambda: sum(not u.is_snapshot for u in updates) == len(frames), 60,
                     lambda: f"the map updates of {len(frames)} frames\n{g.output[-3000:]}")
            done = len(markers)         # markers sent before the last frame was in may show fewer frames
            wait_for(lambda: len(markers) >= done + 2, 30,
                     lambda: f"two mesh markers after the frames\n{g.output[-3000:]}")
            mesh_msg = markers[-1]
            assert reset.wait_for_service(timeout_sec=30)
            future = reset.call_async(ResetMap.Request())
            wait_for(future.done, 30, "the reset_map answer")
            wait_for(lambda: markers[-1].action == Marker.DELETE, 30, lambda: f"the DELETE marker\n{g.output[-3000:]}")
    finally:
        node.close()

    # What the same frames make in a map of our own, with the mapper's parameters.
    values = yaml.safe_load(mapper_yaml.read_text())["/**"]["ros__parameters"]
    own = SemanticMap(**map_kwargs(PARAMS.resolve({k: v for k, v in values.items() if k in PARAMS})))
    for f in frames:
        own.integrate(f, labels=f.labels)
    expected = own.labelled_mesh(MAX_TRIANGLES)

    m = mesh_msg
    assert (m.type, m.action, m.header.frame_id, m.ns, m.id) == (Marker.TRIANGLE_LIST, Marker.ADD, "map",
                                                                 "semantic_map", 0)
    assert (m.scale.x, m.scale.y, m.scale.z, m.pose.orientation.w) == (1.0, 1.0, 1.0, 1.0)
    n_points = len(m.points)
    assert n_points == len(m.colors) and n_points % 3 == 0, (n_points, len(m.colors))
    triangles = n_points // 3
    print(f"mesh marker: {triangles} triangles ({expected.source_triangles} before decimation), "
          f"{len(m.colors)} colours")
    assert 0 < triangles <= MAX_TRIANGLES and expected.decimated
    # The mesh of the same frames (the poses went through a message: the TSDF may differ in its last bits,
    # and a vertex on a cell border may fall the other way, hence the tolerances).
    assert abs(triangles - len(expected)) <= 0.02 * len(expected), (triangles, len(expected))
    xyz = np.array([(p.x, p.y, p.z) for p in m.points])
    rgba = np.array([(c.r, c.g, c.b, c.a) for c in m.colors])
    assert np.isfinite(xyz).all() and (rgba[:, 3] == 1.0).all()
    rgb = np.rint(rgba[:, :3] * 255).astype(int)
    assert {tuple(c) for c in rgb.tolist()} <= {tuple(c) for c in PALETTE.tolist()}
    assert len({tuple(c) for c in rgb.tolist()}) > 3           # several classes, not one colour
    # Each corner is a vertex of that mesh, with that vertex's palette colour.
    from scipy.spatial import cKDTree
    dist, nearest = cKDTree(expected.vertices).query(xyz)
    same = dist < 1e-3
    assert same.mean() > 0.98, same.mean()
    assert (rgb[same] == expected.colors[nearest[same]]).all(axis=1).mean() > 0.98
    # The three corners of a triangle are three different vertices (the list is triangle by triangle).
    tri = xyz.reshape(-1, 3, 3)
    assert (np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 0).all()
