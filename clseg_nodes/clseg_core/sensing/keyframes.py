"""Keyframe selection by camera motion and time (pose intake): a frame is a keyframe when the
camera moved or turned enough, or enough time passed, since the last keyframe."""
from __future__ import annotations

import numpy as np

from clseg_core.common.geometry import pose_step


class KeyframeSelector:
    def __init__(self, min_translation_m: float = 0.0, min_rotation_deg: float = 0.0, min_interval_s: float = 0.0) -> None:
        self.min_translation = min_translation_m
        self.min_rotation = min_rotation_deg
        self.min_interval_ns = int(min_interval_s * 1e9)
        self._last: tuple[int, np.ndarray] | None = None

    def __call__(self, stamp_ns: int, T_map_camera: np.ndarray) -> bool:
        """Whether this frame is a keyframe; all thresholds 0 makes every frame one."""
        if self._last is None:
            self._last = (stamp_ns, T_map_camera)
            return True
        t0, T0 = self._last
        moved, turned = pose_step(T0, T_map_camera)
        thresholds = [(self.min_translation, moved), (self.min_rotation, turned), (self.min_interval_ns, stamp_ns - t0)]
        if all(th <= 0 for th, _ in thresholds) or any(th > 0 and v >= th for th, v in thresholds):
            self._last = (stamp_ns, T_map_camera)
            return True
        return False

    def reset(self) -> None:
        self._last = None
