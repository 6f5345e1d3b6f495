"""ROS messages of the clseg graph -> Foxglove SDK messages (the foxglove_bridge node's one conversion
module): images as `RawImage`, label images coloured with the NYU40 palette, the map cloud as a
`PointCloud` with separate red / green / blue / alpha fields (what Foxglove's 3D panel colours by)."""
from __future__ import annotations

import numpy as np
from foxglove.messages import PackedElementField, PackedElementFieldNumericType, PointCloud, RawImage, Timestamp
from sensor_msgs.msg import Image, PointCloud2

from clseg_core.common.nyu40 import PALETTE
from clseg_nodes.conversions.core import ConversionError, image_to_array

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
