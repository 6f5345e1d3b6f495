"""Decoding sensor_msgs/Image pixels, for rosbags messages and rclpy messages alike (both have
encoding, is_bigendian, height, width, step and a buffer-like data field)."""
from __future__ import annotations

import numpy as np

ENCODINGS = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
             "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "16UC1": (np.uint16, 1), "mono16": (np.uint16, 1),
             "32FC1": (np.float32, 1)}


class ImageError(ValueError):
    """The image cannot be decoded; the message says why."""


def decode_image(msg) -> np.ndarray:
    """The pixels of an Image as a new array: colour as H x W x 3 RGB, mono / depth as H x W."""
    if msg.encoding not in ENCODINGS:
        raise ImageError(f"image encoding '{msg.encoding}' is not supported; expected one of {sorted(ENCODINGS)}")
    if msg.is_bigendian:
        raise ImageError("big-endian images are not supported")
    dtype, channels = ENCODINGS[msg.encoding]
    row = msg.width * channels * np.dtype(dtype).itemsize
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise ImageError(f"image {msg.width}x{msg.height} {msg.encoding}: {len(msg.data)} data bytes, "
                         f"step {msg.step}: truncated or inconsistent")
    rows = np.frombuffer(msg.data, np.uint8, count=msg.step * msg.height).reshape(msg.height, msg.step)
    arr = rows[:, :row].copy().view(dtype)
    arr = arr.reshape(msg.height, msg.width, channels) if channels > 1 else arr.reshape(msg.height, msg.width)
    if msg.encoding == "bgr8":
        return arr[..., ::-1].copy()
    if msg.encoding == "bgra8":
        return arr[..., 2::-1].copy()
    if msg.encoding == "rgba8":
        return arr[..., :3].copy()
    return arr
