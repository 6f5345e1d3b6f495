"""rclpy message <-> numpy conversions shared by the nodes (cv_bridge is not on PyPI).

Arrays go into messages through array.array, which rclpy's generated setters take without
checking every element (a 640x480 image would otherwise cost tens of milliseconds).
"""
from __future__ import annotations

import array
import gc
from collections.abc import Iterator
from contextlib import contextmanager

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from clseg_core.common.geometry import matrix_to_quaternion, pose_to_matrix
from clseg_core.common.images import ImageError, decode_image
from clseg_msgs.msg import ClassProbabilities

class ConversionError(ValueError):
    """A message cannot be converted; the text says what is wrong with it."""


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off for a conversion that makes or reads tens of thousands of
    small message objects (a mesh Marker's points): each collection the allocations trigger scans
    them all again, which cost 5 to 10 times the conversion itself (measured, a 20 000-triangle
    Marker: 0.6-0.9 s instead of 0.09 s). Nothing made there is cyclic; the collector is turned back
    on afterwards if it was on."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def to_stamp(ns: int) -> Time:
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def image_to_array(msg: Image) -> np.ndarray:
    """Pixels of an Image: colour as H x W x 3 RGB, mono / depth as H x W."""
    try:
        return decode_image(msg)
    except ImageError as exc:
        raise ConversionError(str(exc)) from exc


def compressed_to_rgb(msg: CompressedImage) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ConversionError(f"compressed image ({msg.format or 'unknown format'}, {len(msg.data)} bytes) "
                              "cannot be decoded")
    return bgr[..., ::-1]


def array_to_image(arr: np.ndarray, encoding: str, header) -> Image:
    arr = np.ascontiguousarray(arr)
    msg = Image(header=header, height=arr.shape[0], width=arr.shape[1], encoding=encoding, is_bigendian=0,
                step=arr.strides[0])
    msg.data = array.array("B", arr.tobytes())
    return msg


def depth_to_metres(arr: np.ndarray, encoding: str) -> np.ndarray:
    """REP 118 depth as float32 metres, invalid (0 / NaN / inf) as 0."""
    if encoding in ("16UC1", "mono16"):
        return arr.astype(np.float32) / 1000.0
    if encoding == "32FC1":
        d = arr.astype(np.float32, copy=True)
        d[~np.isfinite(d)] = 0.0
        return d
    raise ConversionError(f"depth encoding '{encoding}' is not REP 118 (use 16UC1 mm or 32FC1 m)")


def probabilities_to_msg(ids: np.ndarray, probs: np.ndarray, num_classes: int, header) -> ClassProbabilities:
    """Top-k arrays (k x H x W class ids, k x H x W probabilities in [0, 1]) -> ClassProbabilities."""
    k, h, w = ids.shape
    msg = ClassProbabilities(header=header, height=h, width=w, k=k, num_classes=num_classes)
    msg.class_ids = array.array("B", np.ascontiguousarray(ids, np.uint8).tobytes())
    q = np.clip(np.rint(probs * ClassProbabilities.PROBABILITY_SCALE), 0, 65535).astype(np.uint16)
    msg.probabilities = array.array("H", q.tobytes())
    return msg


def msg_to_probabilities(msg: ClassProbabilities) -> tuple[np.ndarray, np.ndarray]:
    n = msg.k * msg.height * msg.width
    if len(msg.class_ids) != n or len(msg.probabilities) != n:
        raise ConversionError(f"ClassProbabilities {msg.width}x{msg.height} k={msg.k} needs {n} values, has "
                              f"{len(msg.class_ids)} ids and {len(msg.probabilities)} probabilities")
    ids = np.frombuffer(msg.class_ids, np.uint8).reshape(msg.k, msg.height, msg.width)
    probs = np.frombuffer(msg.probabilities, np.uint16).reshape(msg.k, msg.height, msg.width)
    return ids, probs.astype(np.float32) / ClassProbabilities.PROBABILITY_SCALE


def camera_info_K(msg: CameraInfo) -> np.ndarray:
    K = np.asarray(msg.k, np.float64).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ConversionError(f"camera info has no valid intrinsics (fx={K[0, 0]}, fy={K[1, 1]})")
    return K


def pose_to_T(pose: Pose) -> np.ndarray:
    p, q = pose.position, pose.orientation
    return pose_to_matrix(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))


def T_to_pose(T: np.ndarray) -> Pose:
    q = matrix_to_quaternion(T[:3, :3])
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in q)
    return pose
