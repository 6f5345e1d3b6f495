"""The ROS-free frame every converter, generator and node of clseg exchanges."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SensorFrame:
    """One RGB-D frame with its camera pose, in the conventions of the standard bag layout.

    color: H x W x 3 uint8, RGB.
    depth: H x W, registered to color; float32 metres (0 or NaN = invalid) or uint16 millimetres
        (0 = invalid), as REP 118 allows.
    K: 3 x 3 float64 intrinsics of color (and of the registered depth).
    T_map_camera: 4 x 4 float64 pose of the camera optical frame (z forward, x right, y down) in
        the map frame, metres: p_map = T_map_camera @ p_camera.
    labels: H x W uint8 NYU40 class ids (0 = unlabeled) or None when the source has none.
    stamp_ns: capture time, nanoseconds.
    """

    stamp_ns: int
    color: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_map_camera: np.ndarray
    labels: np.ndarray | None = None

    @property
    def height(self) -> int:
        return int(self.color.shape[0])

    @property
    def width(self) -> int:
        return int(self.color.shape[1])

    def depth_m(self) -> np.ndarray:
        """Depth as float32 metres with invalid pixels set to 0."""
        if self.depth.dtype == np.uint16:
            return self.depth.astype(np.float32) / 1000.0
        d = self.depth.astype(np.float32, copy=True)
        d[~np.isfinite(d)] = 0.0
        return d
