"""Which frames may enter the map: the input checks and the pose-jump gate.

Both run before anything is written, and both reject with FrameRejected (the caller's contract: a
rejected frame leaves the map unchanged). The gate is the only part with state: the last accepted
pose, and the track of a pose jump that consecutive frames may confirm as a relocalisation.
"""
from __future__ import annotations

import numpy as np

from clseg_core.common.frames import SensorFrame
from clseg_core.common.geometry import pose_step, rigid_error


class FrameRejected(ValueError):
    """The frame was not integrated; the map is unchanged.

    kind: a short code a caller can act on: ``depth``, ``size``, ``intrinsics``, ``pose``,
    ``pose_jump``; reason: the human-readable explanation.
    """

    def __init__(self, reason: str, kind: str = "invalid") -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


def check_frame(frame: SensorFrame, labels: np.ndarray | None, top_k_ids: np.ndarray | None,
                top_k_probs: np.ndarray | None, measurement_model: str, th_net: float, depth_min: float,
                depth_max: float) -> np.ndarray:
    """The depth in metres (invalid = 0, H x W float32 contiguous) of an acceptable frame, else
    FrameRejected (or ValueError where the arguments do not fit the map's settings)."""
    depth = np.asarray(frame.depth)
    if depth.ndim != 2:
        raise FrameRejected(f"depth must be H x W, got shape {depth.shape}", "size")
    h, w = depth.shape
    color = np.asarray(frame.color)
    if color.shape != (h, w, 3):
        raise FrameRejected(f"color shape {color.shape} does not match depth {h}x{w}", "size")
    if labels is not None and np.shape(labels) != (h, w):
        raise FrameRejected(f"labels shape {np.shape(labels)} does not match depth {h}x{w}", "size")
    if (top_k_ids is None) != (top_k_probs is None):
        raise ValueError("top_k_ids and top_k_probs go together")
    if top_k_ids is not None:
        assert top_k_probs is not None          # checked just above
        shape = np.shape(top_k_ids)
        if (len(shape) != 3 or not (1 <= shape[1] <= h and 1 <= shape[2] <= w)
                or np.shape(top_k_probs) != shape):
            raise FrameRejected(f"top-k shapes {np.shape(top_k_ids)} / {np.shape(top_k_probs)} do not "
                                f"fit depth {h}x{w} (expected k x h x w with h <= {h}, w <= {w})", "size")
    if measurement_model == "confidence" and labels is not None and top_k_probs is None:
        raise ValueError("the 'confidence' measurement model needs top_k_ids / top_k_probs")
    if th_net > 0 and labels is not None and top_k_probs is None:
        raise ValueError("th_net > 0 needs top_k_probs (the network confidence)")
    K = np.asarray(frame.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FrameRejected(f"invalid intrinsics K = {K.tolist()}", "intrinsics")
    T = np.asarray(frame.T_map_camera, dtype=np.float64)
    err = rigid_error(T)
    if err:
        raise FrameRejected(f"pose is not rigid: {err}", "pose")
    if depth.dtype != np.uint16 and not np.isfinite(depth).any():
        raise FrameRejected("depth is NaN/inf everywhere", "depth")
    d = frame.depth_m()
    d[(d < depth_min) | (d > depth_max)] = 0.0
    if not (d > 0).any():
        raise FrameRejected(f"no valid depth in [{depth_min}, {depth_max}] m", "depth")
    return np.ascontiguousarray(d, dtype=np.float32)


class PoseGate:
    """Pose-jump limits between consecutive accepted frames.

    max_translation (m) / max_rotation_deg: the limits. relocalise_after: a pose jump is accepted (as
    the localiser's relocalisation) once this many consecutive frames confirm it, i.e. jumped and
    then moved within the limits from one to the next; the frames before that are rejected. 0 =
    never accept a jump.
    """

    def __init__(self, max_translation: float, max_rotation_deg: float, relocalise_after: int) -> None:
        self.max_translation = max_translation
        self.max_rotation_deg = max_rotation_deg
        self.relocalise_after = relocalise_after
        self.last_pose: np.ndarray | None = None     # T_map_camera of the last accepted frame
        self._jump_track: tuple[np.ndarray, int] | None = None  # (last pose of a jumped track, its length)

    def check(self, T: np.ndarray) -> bool:
        """Whether T_map_camera T is a confirmed (now accepted) pose jump; FrameRejected when it is
        an unconfirmed one. Touches nothing but the jump bookkeeping: accept() records the pose."""
        relocalised = False
        if self.last_pose is not None:
            dt, dr = self._motion(self.last_pose, T)
            if dt > self.max_translation or dr > self.max_rotation_deg:
                track = self._jump_track
                n = track[1] + 1 if track is not None and self._within_limits(track[0], T) else 1
                self._jump_track = (T.copy(), n)
                if not 0 < self.relocalise_after <= n:
                    more = (f"; {self.relocalise_after - n} more consistent frame(s) accept it as a relocalisation"
                            if self.relocalise_after > 0 else "")
                    raise FrameRejected(f"pose jump of {dt:.2f} m / {dr:.1f} deg from the last accepted frame exceeds "
                                        f"{self.max_translation} m / {self.max_rotation_deg} deg{more}", "pose_jump")
                relocalised = True
            self._jump_track = None
        return relocalised

    def accept(self, T: np.ndarray) -> None:
        """The frame with pose T was integrated: the reference of the next check."""
        self.last_pose = T.copy()

    @staticmethod
    def _motion(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
        return pose_step(Ta, Tb)

    def _within_limits(self, Ta: np.ndarray, Tb: np.ndarray) -> bool:
        dt, dr = self._motion(Ta, Tb)
        return dt <= self.max_translation and dr <= self.max_rotation_deg
