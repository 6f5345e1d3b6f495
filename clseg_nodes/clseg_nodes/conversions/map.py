"""MapBlockUpdate and RGBDFrame <-> the ROS-free map and frame types (the mapper publishes what the
pseudo-label node's replica applies; one module for the map-update family), and the mapper's views of
its map for people: the labelled mesh as a visualization_msgs/Marker. The map side is
clseg_core.mapping.export.BlockExport and clseg_core.mapping.mesh.LabelledMesh."""
from __future__ import annotations

import array
import struct
from typing import Callable

import lz4.frame
import numpy as np
import zstandard
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker

from clseg_core.common.frames import SensorFrame
from clseg_core.common.nyu40 import PALETTE
from clseg_core.mapping.export import BlockExport
from clseg_core.mapping.mesh import LabelledMesh
from clseg_msgs.msg import MapBlockUpdate, RGBDFrame
from clseg_nodes.conversions.core import ConversionError, camera_info_K, gc_paused, image_to_array, pose_to_T, stamp_ns


def frame_from_msg(msg: RGBDFrame) -> SensorFrame:
    """The ROS-free frame of an RGBDFrame message (raises ConversionError for malformed ones)."""
    color = image_to_array(msg.color)
    depth = image_to_array(msg.depth)
    if color.ndim != 3 or depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32):
        raise ConversionError(f"colour '{msg.color.encoding}' / depth '{msg.depth.encoding}' encodings are not "
                              "rgb8-like / 16UC1 or 32FC1")
    labels = image_to_array(msg.ground_truth) if msg.ground_truth.height else None
    return SensorFrame(stamp_ns=stamp_ns(msg.header.stamp), color=color, depth=depth,
                       K=camera_info_K(msg.camera_info), T_map_camera=pose_to_T(msg.camera_to_map), labels=labels)


# MapBlockUpdate.compression -> (compress, decompress); level 1: a 320x240 keyframe's update at 5 cm
# shrinks about 10x (`./clseg bench map_updates`), higher levels gain under 2 % at twice the time.
CODECS: dict[str, tuple[Callable[[bytes], bytes], Callable[[bytes], bytes]]] = {
    "zstd": (zstandard.ZstdCompressor(level=1).compress, lambda b: zstandard.ZstdDecompressor().decompress(b)),
    "lz4": (lz4.frame.compress, lz4.frame.decompress),
}
# The five arrays: message field, BlockExport field, dtype (its char is the array.array typecode)
_FIELDS = (("block_keys", "block_keys", np.int32), ("tsdf", "tsdf", np.float32), ("weight", "weight", np.float32),
           ("label_voxels", "label_voxels", np.uint32), ("class_log_probs", "label_logp", np.float32))


def update_msg(export: BlockExport, header: Header, task_id: int, snapshot: bool,
               compression: str = "") -> MapBlockUpdate:
    """A MapBlockUpdate from SemanticMap.export_blocks() (colour is not sent); compression '' (none),
    'zstd' or 'lz4' (see MapBlockUpdate.msg)."""
    msg = MapBlockUpdate(header=header, map_version=int(export.version), task_id=task_id, is_snapshot=snapshot,
                         voxel_size=float(export.voxel_size), block_resolution=int(export.block_resolution),
                         num_classes=int(export.num_classes))
    if compression and compression not in CODECS:
        raise ValueError(f"unknown map update compression '{compression}'; known: {', '.join(CODECS)}")
    data = [(field, dtype, np.ascontiguousarray(export[name], dtype).tobytes()) for field, name, dtype in _FIELDS]
    if not compression:
        for field, dtype, raw in data:
            setattr(msg, field, array.array(np.dtype(dtype).char, raw))
        return msg
    compress = CODECS[compression][0]
    msg.compression = compression
    msg.compressed = b"".join(struct.pack("<I", len(c)) + c for c in (compress(raw) for _, _, raw in data))
    return msg


def update_nbytes(msg: MapBlockUpdate) -> int:
    """Bytes of an update's five arrays (or of their compressed form): what its DDS sample carries."""
    return len(msg.compressed) + sum(len(getattr(msg, field)) * np.dtype(dtype).itemsize for field, _name, dtype in _FIELDS)


def _decompressed(msg: MapBlockUpdate) -> dict[str, bytes]:
    """The five arrays' bytes of a compressed update, by message field (raises ConversionError naming
    what is wrong)."""
    if msg.compression not in CODECS:
        raise ConversionError(f"map update {msg.map_version}: unknown compression '{msg.compression}' (known: "
                              f"{', '.join(CODECS)}); update the receiving node")
    decompress = CODECS[msg.compression][1]
    data, at, out = bytes(msg.compressed), 0, {}
    try:
        for field, _name, _dtype in _FIELDS:
            (n,) = struct.unpack_from("<I", data, at)
            if at + 4 + n > len(data):
                raise ValueError(f"{field} needs {n} bytes, {len(data) - at - 4} left")
            out[field] = decompress(data[at + 4:at + 4 + n])
            at += 4 + n
    except (struct.error, ValueError, RuntimeError, zstandard.ZstdError) as exc:
        raise ConversionError(f"map update {msg.map_version}: its {msg.compression} payload is corrupt or truncated "
                              f"({exc})") from exc
    return out


def export_from_msg(msg: MapBlockUpdate) -> BlockExport:
    """SemanticMap.apply_blocks() input from a MapBlockUpdate (compressed or not)."""
    r = msg.block_resolution
    raw = _decompressed(msg) if msg.compression else {field: getattr(msg, field) for field, _, _ in _FIELDS}
    a = {name: np.frombuffer(raw[field], dtype) for field, name, dtype in _FIELDS}
    n = len(a["block_keys"]) // 3
    return BlockExport(block_keys=a["block_keys"].reshape(n, 3), tsdf=a["tsdf"].reshape(n, r, r, r),
                       weight=a["weight"].reshape(n, r, r, r), label_voxels=a["label_voxels"].astype(np.int64),
                       label_logp=a["label_logp"].reshape(-1, msg.num_classes),
                       version=int(msg.map_version), voxel_size=float(msg.voxel_size), block_resolution=int(r),
                       num_classes=int(msg.num_classes))


MESH_NS, MESH_ID = "semantic_map", 0   # the one mesh marker of the map: each message replaces the last
# The palette as ColorRGBA, one object per class: a Marker names a colour per triangle corner, and
# sharing 41 objects instead of making 3 per triangle halves the time to build one. The values are
# float32 ones, as the message carries them, so that a Marker made here equals the one received.
_PALETTE_RGBA = [ColorRGBA(r=r, g=g, b=b, a=1.0)
                 for r, g, b in (PALETTE / np.float32(255.0)).astype(np.float32).astype(np.float64).tolist()]


def mesh_marker(mesh: LabelledMesh, header: Header) -> Marker:
    """The labelled mesh as a TRIANGLE_LIST Marker (ns "semantic_map", id 0, identity pose, scale 1):
    `points` has the three corners of each triangle in turn and `colors` the palette colour of each
    corner's vertex label, one entry per point, as RViz and Marker consumers expect."""
    msg = Marker(header=header, ns=MESH_NS, id=MESH_ID, type=Marker.TRIANGLE_LIST, action=Marker.ADD,
                 frame_locked=False)
    msg.pose.orientation.w = 1.0
    msg.scale.x = msg.scale.y = msg.scale.z = 1.0
    msg.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    corners = mesh.triangles.reshape(-1)
    # One Point per vertex, shared by the corners that name it (a vertex is in about six triangles):
    # building Python message objects is what this costs, not the arrays. check_fields=False skips
    # the per-field type asserts of the generated classes (the values are floats by construction).
    with gc_paused():
        points = [Point(x=x, y=y, z=z, check_fields=False) for x, y, z in mesh.vertices.astype(np.float64).tolist()]
        msg.points = [points[i] for i in corners.tolist()]
        msg.colors = [_PALETTE_RGBA[c] for c in mesh.labels[corners].tolist()]
    return msg


def mesh_delete_marker(header: Header) -> Marker:
    """The Marker that removes the mesh marker (the map was cleared)."""
    return Marker(header=header, ns=MESH_NS, id=MESH_ID, type=Marker.TRIANGLE_LIST, action=Marker.DELETE)
