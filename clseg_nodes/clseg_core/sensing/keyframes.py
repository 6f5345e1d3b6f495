"""Keyframe selection by camera motion and time (pose intake): a frame is a keyframe when the
camera moved or turned enough since the last keyframe, or when the next keyframe by time is due.

By time means a period, on a fixed schedule: with an interval of 0.1 s a 30 Hz camera gives every
third frame, and when the frame a keyframe was due on never reaches pose intake (the segmentation
node skipped it), the next frame is the keyframe and the schedule stays where it was; measuring from
the last keyframe instead would shift every later keyframe by a frame and lose a third of a keyframe
per missing frame (9.7 instead of 10 a second with 9 % of frames skipped)."""
from __future__ import annotations

import numpy as np

from clseg_core.common.geometry import pose_step

# A frame up to this share of the interval before the due time counts as on time: stamps of a
# 30 Hz camera put three frames 99.99 ms apart, and real cameras jitter by a few ms.
DUE_TOLERANCE = 0.25


class KeyframeSelector:
    def __init__(self, min_translation_m: float = 0.0, min_rotation_deg: float = 0.0, interval_s: float = 0.0) -> None:
        self.min_translation = min_translation_m
        self.min_rotation = min_rotation_deg
        self.interval_ns = int(interval_s * 1e9)
        self._last_pose: np.ndarray | None = None   # T_map_camera of the last keyframe
        self._due_ns = 0   # when the next keyframe by time is due (valid once _last_pose is set)

    def __call__(self, stamp_ns: int, T_map_camera: np.ndarray) -> bool:
        """Whether this frame is a keyframe; all thresholds 0 makes every frame one."""
        if self._last_pose is None or (self.min_translation <= 0 and self.min_rotation <= 0 and self.interval_ns <= 0):
            self._keyframe(stamp_ns, T_map_camera, on_schedule=False)
            return True
        moved, turned = pose_step(self._last_pose, T_map_camera)
        by_motion = (0 < self.min_translation <= moved) or (0 < self.min_rotation <= turned)
        by_time = self.interval_ns > 0 and stamp_ns >= self._due_ns - DUE_TOLERANCE * self.interval_ns
        if not (by_motion or by_time):
            return False
        # On schedule when at most half an interval late; after a longer gap (frames lost, a pause)
        # the schedule restarts here rather than catching up with a burst of keyframes.
        self._keyframe(stamp_ns, T_map_camera,
                       on_schedule=by_time and not by_motion and stamp_ns - self._due_ns < self.interval_ns // 2)
        return True

    def _keyframe(self, stamp_ns: int, T_map_camera: np.ndarray, on_schedule: bool) -> None:
        self._last_pose = T_map_camera
        self._due_ns = (self._due_ns if on_schedule else stamp_ns) + self.interval_ns

    def reset(self) -> None:
        self._last_pose = None
