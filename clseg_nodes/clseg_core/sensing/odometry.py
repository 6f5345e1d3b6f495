"""Camera poses from RGB-D alone, for recordings without poses (thesis 4.4 assumes given poses).

`RgbdOdometry` is frame-to-model odometry built from Open3D's tensor pipelines:

* the model is a geometry-only `SemanticMap` (Open3D `VoxelBlockGrid` TSDF) of its own;
* each new depth frame is aligned to the depth that the model ray-casts from the previous pose,
  by Open3D's multi-scale point-to-plane RGB-D odometry
  (`open3d.t.pipelines.odometry.rgbd_odometry_multi_scale`), then fused at its new pose.

Aligning to the model rather than to the previous frame drifts less. Why not Open3D's ready-made
`t.pipelines.slam.Model`: its ray cast samples the TSDF at the grid point below each ray sample,
which shifts the model surface by up to a voxel; tracked against itself frame after frame, that bias
walks the trajectory away (measured on the synthetic room: 9 cm median error over a 57 cm path at
2 cm voxels, 5 cm at 1 cm), whereas `SemanticMap.raycast` corrects it.

Speed: at `track_scale` 0.5 (the default) the model is ray-cast and the frame aligned at half the
image size (every second pixel; the pyramid then has one level less), and the frame is still fused
at full size: the ray cast of a 2 cm model was most of the time per frame (measured below).

Fusion: a frame is fused only when the camera moved at least `fuse_min_step_m` (1 cm, half the default
voxel) or turned `fuse_min_step_deg` (1 degree) since the last fused frame; a camera that barely moves
adds almost nothing to the model, and fusion at full size is a third of the time per frame. Every
frame is still tracked against the model. 0 and 0 fuse every frame.

Large motion: Open3D's odometry starts from the previous pose and converges only when the camera
moved little. With a colour image (`track(depth, K, color)`), ORB features of this frame are
matched to the previous frame's, lifted to 3D with the previous depth and solved by PnP + RANSAC
(OpenCV); when enough of them agree, that motion is the initial guess of the depth alignment
instead of "no motion". The depth alignment has the last word (the result is checked as before).
The features cost a quarter of the time per frame and a slowly moving camera does not need them, so
they are made on demand: tried first while the motion is large (a step of 2 cm or 2 degrees within
the last 30 frames, or a frame only the features could track), otherwise only when the alignment
from "no motion" failed, and then the frame is aligned again from their motion. While the motion is
large, the last step repeated (a constant-velocity guess; `predict_motion`) is tried before the
features, and they are made only when its alignment fails: a camera on a robot or in a hand moves
smoothly from one frame to the next, and the guess costs nothing. 500 features over
4 pyramid levels (OpenCV's default is 8): between two frames of a video the scale hardly changes;
300 features were too few at 5 cm per frame on 7-Scenes seq-b.

The first frame of a sequence defines the map frame (its camera pose is `initial_pose`, the
identity by default). A frame whose alignment is poor (fitness below `min_fitness`, or a step
larger than `max_step_m`) is lost: it gets the last good pose and is not fused, so that one bad frame
does not corrupt the model. The poses are estimates: callers must say so (pose_intake logs it).
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from clseg_core.common.frames import SensorFrame
from clseg_core.common.geometry import pose_step
from clseg_core.mapping.admission import FrameRejected
from clseg_core.mapping.semantic_map import SemanticMap


# Motion between frames from which the colour features are tried before the depth alignment, and for how
# many frames after such a step (or after a frame that only the features could track).
FEATURE_STEP_M = 0.02
FEATURE_STEP_DEG = 2.0
FEATURE_HOLD_FRAMES = 30


def _moved(T0: np.ndarray, T1: np.ndarray, metres: float, degrees: float) -> bool:
    """Whether the camera pose T1 is at least `metres` or `degrees` away from T0 (4 x 4 camera-to-map)."""
    moved, turned = pose_step(T0, T1)
    return moved >= metres or turned >= degrees


class _View:
    """A colour image and its ORB features, detected the first time they are asked for (most frames of
    a slowly moving camera never need them)."""

    def __init__(self, color: np.ndarray) -> None:
        self.color = color
        self._features: tuple[Sequence[cv2.KeyPoint], np.ndarray] | None = None
        self._done = False

    def features(self, orb: cv2.ORB, min_count: int) -> tuple[Sequence[cv2.KeyPoint], np.ndarray] | None:
        if not self._done:
            gray = cv2.cvtColor(np.ascontiguousarray(self.color[..., :3]), cv2.COLOR_RGB2GRAY)
            kps, desc = orb.detectAndCompute(gray, None)
            self._features = (kps, desc) if desc is not None and len(kps) >= min_count else None
            self._done = True
        return self._features


@dataclass
class TrackResult:
    T_map_camera: np.ndarray   # 4 x 4 camera-to-map (the last good pose when lost)
    tracked: bool              # False: the alignment failed and the frame is lost
    fitness: float             # fraction of valid pixels with a correspondence (1.0 for the first frame)
    inlier_rmse: float         # m
    ms: float                  # wall time of this call


class RgbdOdometry:
    """Frame-to-model RGB-D odometry (see the module docstring). Not thread-safe."""

    def __init__(self, voxel_size: float = 0.02, depth_min: float = 0.1, depth_max: float = 4.0,
                 depth_diff: float = 0.07, min_fitness: float = 0.3, max_step_m: float = 0.3,
                 iterations: tuple[int, ...] = (6, 3, 1), initial_pose: np.ndarray | None = None,
                 track_scale: float = 0.5, features: bool = True, min_feature_inliers: int = 30,
                 orb_features: int = 500, orb_levels: int = 4, fuse_min_step_m: float = 0.01,
                 fuse_min_step_deg: float = 1.0, predict_motion: bool = True) -> None:
        if track_scale not in (1.0, 0.5, 0.25):
            raise ValueError(f"track_scale must be 1.0, 0.5 or 0.25, not {track_scale}")
        self.voxel_size, self.depth_min, self.depth_max = voxel_size, depth_min, depth_max
        self.step = int(round(1 / track_scale))
        # One pyramid level less per halving: the coarsest level stays the same size.
        iterations = iterations[:max(1, len(iterations) - (self.step.bit_length() - 1))]
        self.features, self.min_feature_inliers = features, min_feature_inliers
        self._orb = cv2.ORB.create(nfeatures=orb_features, nlevels=orb_levels, fastThreshold=10) if features else None
        self.fuse_min_step_m, self.fuse_min_step_deg = fuse_min_step_m, fuse_min_step_deg
        self.predict_motion = predict_motion
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True) if features else None
        self.min_fitness, self.max_step_m = min_fitness, max_step_m
        self.criteria = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(n) for n in iterations]
        self.loss = o3d.t.pipelines.odometry.OdometryLossParams(depth_outlier_trunc=depth_diff)
        self.initial_pose = np.eye(4) if initial_pose is None else np.asarray(initial_pose, np.float64)
        self.reset()

    def reset(self, initial_pose: np.ndarray | None = None) -> None:
        """Start a new sequence (a new room): empty model, the next frame defines the map frame."""
        if initial_pose is not None:
            self.initial_pose = np.asarray(initial_pose, np.float64)
        self._model = SemanticMap(voxel_size=self.voxel_size, depth_min=self.depth_min, depth_max=self.depth_max,
                                  max_translation=np.inf, max_rotation_deg=np.inf)
        self._T = self.initial_pose.copy()
        self._T_fused = self._T            # the pose of the last fused frame
        self._started = False
        self._blank: tuple[np.ndarray, o3d.t.geometry.Image] | None = None  # black colour of the frame size
        self._prev: tuple[_View, np.ndarray] | None = None  # colour (features made on demand) and depth of the last good frame
        self._feature_hold = 0  # frames left in which the feature motion is tried first (motion was large)
        self._velocity: np.ndarray | None = None  # the last step (previous camera -> this one) between two tracked frames
        self.frames = 0
        self.lost = 0
        self.feature_inits = 0  # frames whose alignment started from the feature motion
        self.feature_only = 0   # frames tracked by the feature motion alone (degenerate depth)
        self.predicted = 0      # frames tracked from the constant-velocity guess (no features needed)
        self.fused = 0          # frames fused into the model

    def track(self, depth_m: np.ndarray, K: np.ndarray, color: np.ndarray | None = None) -> TrackResult:
        """Pose of one depth frame (H x W float32 metres, 0 / NaN = invalid) with intrinsics K; with
        its H x W x 3 uint8 colour image, large motion is initialised from colour features."""
        t0 = time.perf_counter()
        depth = np.asarray(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f"depth must be H x W, got shape {depth.shape}")
        depth = np.where(np.isfinite(depth) & (depth >= self.depth_min) & (depth <= self.depth_max), depth, 0.0)
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        K = np.asarray(K, np.float64)
        h, w = depth.shape
        s = self.step
        small = np.ascontiguousarray(depth[::s, ::s]) if s > 1 else depth
        Ks = K.copy()
        Ks[:2] /= s                          # pixel (u, v) of the small image is pixel (s u, s v)
        if self._blank is None or self._blank[0].shape[:2] != (h, w):
            # Tracking and fusion use depth only, but both APIs take a colour image too.
            self._blank = (np.zeros((h, w, 3), np.uint8), o3d.t.geometry.Image(o3c.Tensor(np.zeros(small.shape + (3,), np.float32))))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        blank = self._blank[0]
        view = _View(color) if self._orb is not None and color is not None else None
        tracked, fitness, rmse, T_guess, delta = True, 1.0, 0.0, self._T, np.eye(4)
        predicted = False
        if self._started and self._feature_hold > 0 and self.predict_motion and self._velocity is not None:
            # Motion has been large: first the last step again (a camera on a robot or in a hand moves
            # smoothly), which needs no features; they come in only when that alignment fails.
            T_guess = self._T @ self._velocity
            tracked, fitness, rmse, delta = self._align(small, Ks, T_guess)
            predicted = tracked
            self.predicted += int(predicted)
        if self._started and not predicted:
            init, inliers = None, 0
            if self._feature_hold > 0 and view is not None:      # motion has been large: features first
                init, inliers = self._feature_motion(view, K)
            T_guess = self._T @ init if init is not None else self._T
            tracked, fitness, rmse, delta = self._align(small, Ks, T_guess)
            if not tracked and init is None and view is not None:
                # Depth alone from "no motion" failed: a larger step, or a surface depth cannot pin down.
                init, inliers = self._feature_motion(view, K)
                if init is not None:
                    T_guess = self._T @ init
                    tracked, fitness, rmse, delta = self._align(small, Ks, T_guess)
                    self._feature_hold = FEATURE_HOLD_FRAMES
            self.feature_inits += int(init is not None)
            if not tracked and init is not None and inliers >= 2 * self.min_feature_inliers \
                    and float(np.linalg.norm(init[:3, 3])) <= self.max_step_m:
                # Depth alone is degenerate (a flat wall, a close-up: "singular 6x6 system" or too few
                # correspondences) but many colour features agree: their motion stands.
                delta, tracked = np.eye(4), True
                self.feature_only += 1
                self._feature_hold = FEATURE_HOLD_FRAMES
        if tracked:
            T = T_guess @ delta if self._started else self._T
            try:
                if not self._started or self._moved_since_fused(T):
                    self._model.integrate(SensorFrame(0, blank, depth, K, T))
                    self._T_fused = T
                    self.fused += 1
            except FrameRejected:
                tracked = False              # no valid depth: nothing to track against or fuse
            else:
                if self._started and _moved(self._T, T, FEATURE_STEP_M, FEATURE_STEP_DEG):
                    self._feature_hold = FEATURE_HOLD_FRAMES
                else:
                    self._feature_hold = max(0, self._feature_hold - 1)
                self._velocity = np.linalg.inv(self._T) @ T if self._started else None
                self._T, self._started = T, True
                if view is not None:
                    self._prev = (view, depth)
        if not tracked:
            self._velocity = None            # the next step is not known to follow on from the last one
        self.frames += 1
        self.lost += int(not tracked)
        return TrackResult(self._T.copy(), tracked, fitness, rmse, (time.perf_counter() - t0) * 1e3)

    def _align(self, small: np.ndarray, Ks: np.ndarray, T_guess: np.ndarray) -> tuple[bool, float, float, np.ndarray]:
        """Open3D's depth alignment of this (small) frame to the model ray-cast from T_guess: (tracked,
        fitness relative to the valid pixels, inlier rmse, delta: this frame -> the guessed pose)."""
        assert self._blank is not None                   # made by track
        blank_o3d = self._blank[1]
        hs, ws = small.shape
        model_depth = self._model.raycast_depth(Ks, T_guess, ws, hs, blocks=self._model.last_blocks)
        source = o3d.t.geometry.RGBDImage(blank_o3d, o3d.t.geometry.Image(o3c.Tensor(small)))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        target = o3d.t.geometry.RGBDImage(blank_o3d, o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(model_depth))))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        try:
            res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                source, target, o3c.Tensor(Ks), o3c.Tensor(np.eye(4)), 1.0, self.depth_max, self.criteria,  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
                o3d.t.pipelines.odometry.Method.PointToPlane, self.loss)
        except RuntimeError:                             # "Singular 6x6 linear system": too little overlap
            return False, 0.0, float("nan"), np.eye(4)
        delta = res.transformation.numpy()
        # Open3D's fitness is over all pixels; relative to the valid ones it does not
        # punish a camera that sees little (close-ups, holes).
        fitness = float(res.fitness) / max(float((small > 0).mean()), 1e-6)
        step = np.linalg.inv(self._T) @ T_guess @ delta   # the whole motion since the last good pose
        tracked = (bool(np.isfinite(delta).all()) and fitness >= self.min_fitness
                   and float(np.linalg.norm(step[:3, 3])) <= self.max_step_m)
        return tracked, fitness, float(res.inlier_rmse), delta

    def _moved_since_fused(self, T: np.ndarray) -> bool:
        """Whether the camera moved at least fuse_min_step_m or fuse_min_step_deg since the last fused frame."""
        if self.fuse_min_step_m <= 0 and self.fuse_min_step_deg <= 0:
            return True
        return _moved(self._T_fused, T, self.fuse_min_step_m, self.fuse_min_step_deg)

    def _feature_motion(self, view: _View, K: np.ndarray) -> tuple[np.ndarray | None, int]:
        """Motion (this frame -> previous frame's camera, 4 x 4) from ORB matches lifted to 3D with the
        previous depth and PnP + RANSAC, and its inlier count; None when too few matches agree."""
        if self._prev is None:
            return None, 0
        assert self._orb is not None and self._matcher is not None     # a _View exists only with features on
        prev, depth0 = self._prev
        f0, f1 = prev.features(self._orb, self.min_feature_inliers), view.features(self._orb, self.min_feature_inliers)
        if f0 is None or f1 is None:
            return None, 0
        (kps0, desc0), (kps1, desc1) = f0, f1
        matches = self._matcher.match(desc0, desc1)
        if len(matches) < self.min_feature_inliers:
            return None, 0
        uv0 = np.array([kps0[m.queryIdx].pt for m in matches], np.float64)
        uv1 = np.array([kps1[m.trainIdx].pt for m in matches], np.float64)
        h, w = depth0.shape
        ui, vi = np.clip(np.round(uv0).astype(int), 0, [w - 1, h - 1]).T
        z = depth0[vi, ui].astype(np.float64)
        ok = z > 0
        if ok.sum() < self.min_feature_inliers:
            return None, 0
        pts0 = np.stack([(uv0[ok, 0] - K[0, 2]) / K[0, 0] * z[ok], (uv0[ok, 1] - K[1, 2]) / K[1, 1] * z[ok], z[ok]], 1)
        found, rvec, tvec, inliers = cv2.solvePnPRansac(pts0, uv1[ok], K, None, reprojectionError=2.0,
                                                        iterationsCount=100, flags=cv2.SOLVEPNP_EPNP)
        if not found or inliers is None or len(inliers) < self.min_feature_inliers:
            return None, 0
        R, _ = cv2.Rodrigues(rvec)
        T_cur_prev = np.eye(4)                      # previous camera's points into this camera
        T_cur_prev[:3, :3], T_cur_prev[:3, 3] = R, tvec[:, 0]
        return np.linalg.inv(T_cur_prev), len(inliers)  # this camera -> previous camera
