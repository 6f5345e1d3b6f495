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

Large motion: Open3D's odometry starts from the previous pose and converges only when the camera
moved little. With a colour image (`track(depth, K, color)`), ORB features of this frame are
matched to the previous frame's, lifted to 3D with the previous depth and solved by PnP + RANSAC
(OpenCV); when enough of them agree, that motion is the initial guess of the depth alignment
instead of "no motion". The depth alignment has the last word (the result is checked as before).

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
from clseg_core.mapping.admission import FrameRejected
from clseg_core.mapping.semantic_map import SemanticMap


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
                 track_scale: float = 0.5, features: bool = True, min_feature_inliers: int = 30) -> None:
        if track_scale not in (1.0, 0.5, 0.25):
            raise ValueError(f"track_scale must be 1.0, 0.5 or 0.25, not {track_scale}")
        self.voxel_size, self.depth_min, self.depth_max = voxel_size, depth_min, depth_max
        self.step = int(round(1 / track_scale))
        # One pyramid level less per halving: the coarsest level stays the same size.
        iterations = iterations[:max(1, len(iterations) - (self.step.bit_length() - 1))]
        self.features, self.min_feature_inliers = features, min_feature_inliers
        self._orb = cv2.ORB.create(nfeatures=500, fastThreshold=10) if features else None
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
        self._started = False
        self._blank: tuple[np.ndarray, o3d.t.geometry.Image] | None = None  # black colour of the frame size
        self._prev: tuple[Sequence[cv2.KeyPoint], np.ndarray, np.ndarray] | None = None  # keypoints, descriptors, depth of the last good frame
        self.frames = 0
        self.lost = 0
        self.feature_inits = 0  # frames whose alignment started from the feature motion
        self.feature_only = 0   # frames tracked by the feature motion alone (degenerate depth)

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
        hs, ws = small.shape
        if self._blank is None or self._blank[0].shape[:2] != (h, w):
            # Tracking and fusion use depth only, but both APIs take a colour image too.
            self._blank = (np.zeros((h, w, 3), np.uint8), o3d.t.geometry.Image(o3c.Tensor(np.zeros((hs, ws, 3), np.float32))))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        blank, blank_o3d = self._blank
        feats = self._features(color) if self._orb is not None and color is not None else None
        tracked, fitness, rmse = True, 1.0, 0.0
        if self._started:
            init, inliers = self._feature_motion(feats, K) if feats is not None and self._prev is not None else (None, 0)
            self.feature_inits += int(init is not None)
            T_guess = self._T @ init if init is not None else self._T
            model_depth = self._model.raycast_depth(Ks, T_guess, ws, hs, blocks=self._model.last_blocks)
            source = o3d.t.geometry.RGBDImage(blank_o3d, o3d.t.geometry.Image(o3c.Tensor(small)))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
            target = o3d.t.geometry.RGBDImage(blank_o3d, o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(model_depth))))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
            try:
                res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                    source, target, o3c.Tensor(Ks), o3c.Tensor(np.eye(4)), 1.0, self.depth_max, self.criteria,  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
                    o3d.t.pipelines.odometry.Method.PointToPlane, self.loss)
            except RuntimeError:                         # "Singular 6x6 linear system": too little overlap
                tracked, fitness, rmse = False, 0.0, float("nan")
            else:
                delta = res.transformation.numpy()       # source (this frame) -> target (the guessed pose)
                # Open3D's fitness is over all pixels; relative to the valid ones it does not
                # punish a camera that sees little (close-ups, holes).
                fitness = float(res.fitness) / max(float((small > 0).mean()), 1e-6)
                rmse = float(res.inlier_rmse)
                step = np.linalg.inv(self._T) @ T_guess @ delta   # the whole motion since the last good pose
                tracked = (bool(np.isfinite(delta).all()) and fitness >= self.min_fitness
                           and float(np.linalg.norm(step[:3, 3])) <= self.max_step_m)
            if not tracked and init is not None and inliers >= 2 * self.min_feature_inliers \
                    and float(np.linalg.norm(init[:3, 3])) <= self.max_step_m:
                # Depth alone is degenerate (a flat wall, a close-up: "singular 6x6 system" or too few
                # correspondences) but many colour features agree: their motion stands.
                delta, tracked = np.eye(4), True
                self.feature_only += 1
        if tracked:
            T = T_guess @ delta if self._started else self._T
            try:
                self._model.integrate(SensorFrame(0, blank, depth, K, T))
            except FrameRejected:
                tracked = False              # no valid depth: nothing to track against or fuse
            else:
                self._T, self._started = T, True
                if feats is not None:
                    self._prev = (feats[0], feats[1], depth)
        self.frames += 1
        self.lost += int(not tracked)
        return TrackResult(self._T.copy(), tracked, fitness, rmse, (time.perf_counter() - t0) * 1e3)

    def _features(self, color: np.ndarray) -> tuple[Sequence[cv2.KeyPoint], np.ndarray] | None:
        gray = cv2.cvtColor(np.ascontiguousarray(color[..., :3]), cv2.COLOR_RGB2GRAY)
        assert self._orb is not None                     # called only with features on
        kps, desc = self._orb.detectAndCompute(gray, None)
        return (kps, desc) if desc is not None and len(kps) >= self.min_feature_inliers else None

    def _feature_motion(self, feats: tuple[Sequence[cv2.KeyPoint], np.ndarray], K: np.ndarray) -> tuple[np.ndarray | None, int]:
        """Motion (this frame -> previous frame's camera, 4 x 4) from ORB matches lifted to 3D with the
        previous depth and PnP + RANSAC, and its inlier count; None when too few matches agree."""
        assert self._prev is not None and self._matcher is not None     # called only with both
        kps0, desc0, depth0 = self._prev
        kps1, desc1 = feats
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
