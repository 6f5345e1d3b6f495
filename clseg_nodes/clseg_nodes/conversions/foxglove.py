"""ROS messages of the clseg graph -> Foxglove SDK messages (the foxglove_bridge node's one conversion
module): images as `RawImage`, label images coloured with the NYU40 palette, the map cloud as a
`PointCloud` with separate red / green / blue / alpha fields (what Foxglove's 3D panel colours by), the
map mesh (a TRIANGLE_LIST `visualization_msgs/Marker`) as a `SceneUpdate` with one indexed
`TriangleListPrimitive` with per-vertex colours."""
from __future__ import annotations

from operator import attrgetter

import numpy as np
from foxglove.messages import (
    Color,
    Duration,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    PointCloud,
    Pose,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import Marker

from clseg_core.common.nyu40 import PALETTE
from clseg_nodes.conversions.core import ConversionError, gc_paused, image_to_array

F32, U8 = PackedElementFieldNumericType.Float32, PackedElementFieldNumericType.Uint8
CLOUD_FIELDS = [PackedElementField(name=n, offset=o, type=t) for n, o, t in
                (("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("red", 12, U8), ("green", 13, U8), ("blue", 14, U8),
                 ("alpha", 15, U8), ("label", 16, F32))]
CLOUD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                        ("alpha", "u1"), ("label", "<f4")])


def timestamp(header) -> Timestamp:
    return Timestamp(sec=int(header.stamp.sec), nsec=int(header.stamp.nanosec))


def raw_image(arr: np.ndarray, encoding: str, header) -> RawImage:
    """A RawImage of an H x W (x C) uint8 / float32 array, stamped and framed like `header`."""
    arr = np.ascontiguousarray(arr)
    return RawImage(timestamp=timestamp(header), frame_id=header.frame_id, width=arr.shape[1], height=arr.shape[0],
                    encoding=encoding, step=arr.strides[0], data=arr.tobytes())


def colour_image(msg: Image) -> RawImage:
    """A colour sensor_msgs/Image as rgb8 (bgr8 / rgba8 / bgra8 converted)."""
    arr = image_to_array(msg)
    if arr.ndim != 3 or arr.dtype != np.uint8:
        raise ConversionError(f"colour image encoding '{msg.encoding}' is not rgb8-like")
    if msg.encoding.startswith("bgr"):
        arr = arr[..., 2::-1]
    return raw_image(arr[..., :3], "rgb8", msg.header)


def label_colours(msg: Image) -> np.ndarray:
    """A mono8 NYU40 label image as H x W x 3 uint8 in the class palette (ids past 40 as 40)."""
    labels = image_to_array(msg)
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise ConversionError(f"label image encoding '{msg.encoding}' is not mono8")
    return PALETTE[np.minimum(labels, len(PALETTE) - 1)]


def label_image(msg: Image) -> RawImage:
    """A mono8 NYU40 label image as rgb8 in the class palette (0 = unlabeled)."""
    return raw_image(label_colours(msg), "rgb8", msg.header)


def confidence_image(msg: Image) -> RawImage:
    """A 32FC1 confidence in [0, 1] as mono8 (0..255), which every Foxglove image panel shows."""
    conf = image_to_array(msg)
    if conf.ndim != 2 or conf.dtype != np.float32:
        raise ConversionError(f"confidence image encoding '{msg.encoding}' is not 32FC1")
    return raw_image((np.clip(np.nan_to_num(conf), 0.0, 1.0) * 255).astype(np.uint8), "mono8", msg.header)


def cloud_points(msg: PointCloud2) -> np.ndarray:
    """The mapper's semantic_map/cloud (x y z float32, rgb packed uint32, label uint32) as CLOUD_DTYPE
    points (separate colour channels, alpha 255)."""
    names = [f.name for f in msg.fields]
    if names[:5] != ["x", "y", "z", "rgb", "label"] or msg.point_step != 20:
        raise ConversionError(f"cloud fields {names} (point_step {msg.point_step}) are not the mapper's x y z rgb label")
    src = np.frombuffer(bytes(msg.data), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"),
                                                ("label", "<u4")])
    out = np.empty(len(src), CLOUD_DTYPE)
    for axis in "xyz":
        out[axis] = src[axis]
    out["red"], out["green"], out["blue"] = (src["rgb"] >> 16) & 255, (src["rgb"] >> 8) & 255, src["rgb"] & 255
    out["alpha"] = 255
    out["label"] = src["label"]
    return out


def map_cloud(msg: PointCloud2) -> PointCloud:
    """The mapper's cloud as a Foxglove PointCloud with separate colour fields (what the 3D panel colours by)."""
    return PointCloud(timestamp=timestamp(msg.header), frame_id=msg.header.frame_id, point_stride=CLOUD_DTYPE.itemsize,
                      fields=CLOUD_FIELDS, data=cloud_points(msg).tobytes())


def mesh_entity_id(msg: Marker) -> str:
    """The SceneEntity id of a marker: its namespace and id, as RViz keys markers."""
    return f"{msg.ns}/{msg.id}"


def mesh_arrays(msg: Marker) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A TRIANGLE_LIST Marker (three points per triangle, one colour per point or none) as an indexed
    mesh: (vertices V x 3 float64 in the marker's frame, scaled by marker.scale; colours V x 4 float64
    rgba 0..1, or 0 x 4 without per-point colours; indices 3T uint32). Corners with the same position
    and colour become one vertex (the mapper's mesh shares each vertex among about six triangles)."""
    if msg.type != Marker.TRIANGLE_LIST:
        raise ConversionError(f"marker type {msg.type} is not TRIANGLE_LIST ({Marker.TRIANGLE_LIST})")
    n = len(msg.points)
    if n % 3 or (msg.colors and len(msg.colors) != n):
        raise ConversionError(f"a TRIANGLE_LIST needs 3 points per triangle and one colour per point (or none): "
                              f"{n} points, {len(msg.colors)} colours")
    # A dict keyed by (position, colour) tuples: one pass, first-corner order, and several times faster
    # than np.unique over the rows (a sort) or than per-point attribute reads into an array.
    points = list(map(attrgetter("x", "y", "z"), msg.points))
    keys = list(zip(points, map(attrgetter("r", "g", "b", "a"), msg.colors))) if msg.colors else points
    index: dict = {}
    indices = np.array([index.setdefault(k, len(index)) for k in keys], np.uint32)
    unique = list(index)
    if msg.colors:
        vertices = np.array([k[0] for k in unique], np.float64).reshape(-1, 3)
        colours = np.array([k[1] for k in unique], np.float64).reshape(-1, 4)
    else:
        vertices, colours = np.array(unique, np.float64).reshape(-1, 3), np.zeros((0, 4))
    return vertices * np.array([msg.scale.x, msg.scale.y, msg.scale.z]), colours, indices


def map_mesh(msg: Marker) -> SceneUpdate:
    """The mapper's semantic_map/mesh Marker as a SceneUpdate: ADD -> one entity (id "ns/id", the
    marker's frame, pose and lifetime) with one TriangleListPrimitive (shared vertices + indices,
    per-vertex colours, or the marker's colour without them); DELETE / DELETEALL -> a deletion."""
    stamp = timestamp(msg.header)
    if msg.action in (Marker.DELETE, Marker.DELETEALL):
        kind = SceneEntityDeletionType.MatchingId if msg.action == Marker.DELETE else SceneEntityDeletionType.All
        return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=stamp, type=kind, id=mesh_entity_id(msg))])
    if msg.action != Marker.ADD:
        raise ConversionError(f"marker action {msg.action} is not ADD, DELETE or DELETEALL")
    with gc_paused():
        return _mesh_update(msg, stamp)


def _mesh_update(msg: Marker, stamp: Timestamp) -> SceneUpdate:
    """map_mesh of an ADD marker."""
    vertices, colours, indices = mesh_arrays(msg)
    p, q = msg.pose.position, msg.pose.orientation
    # One Color per distinct colour (a palette has 41), shared by the vertices that have it.
    palette, which = np.unique(colours, axis=0, return_inverse=True)
    shared = [Color(r=r, g=g, b=b, a=a) for r, g, b, a in palette.tolist()]
    c = msg.color
    primitive = TriangleListPrimitive(
        pose=Pose(position=Vector3(x=p.x, y=p.y, z=p.z), orientation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)),
        points=[Point3(x=x, y=y, z=z) for x, y, z in vertices.tolist()],
        color=None if len(colours) else Color(r=c.r, g=c.g, b=c.b, a=c.a),
        colors=[shared[i] for i in which.reshape(-1).tolist()] if len(colours) else None,
        indices=indices.tolist())
    lifetime = msg.lifetime
    entity = SceneEntity(timestamp=stamp, frame_id=msg.header.frame_id, id=mesh_entity_id(msg),
                         lifetime=Duration(int(lifetime.sec), int(lifetime.nanosec)) if lifetime.sec or lifetime.nanosec
                         else None, frame_locked=bool(msg.frame_locked), triangles=[primitive])
    return SceneUpdate(entities=[entity])
