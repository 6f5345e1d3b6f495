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

The first frame of a sequence defines the map frame (its camera pose is `initial_pose`, the
identity by default). A frame whose alignment is poor (fitness below `min_fitness`, or a step
larger than `max_step_m`) is lost: it gets the last good pose and is not fused, so that one bad frame
does not corrupt the model. The poses are estimates: callers must say so (pose_intake logs it).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import open3d.core as o3c

from clseg_core.frames import SensorFrame
from clseg_core.semantic_map import FrameRejected, SemanticMap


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
                 iterations: tuple[int, ...] = (6, 3, 1), initial_pose: np.ndarray | None = None) -> None:
        self.voxel_size, self.depth_min, self.depth_max = voxel_size, depth_min, depth_max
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
        self.frames = 0
        self.lost = 0

    def track(self, depth_m: np.ndarray, K: np.ndarray) -> TrackResult:
        """Pose of one depth frame (H x W float32 metres, 0 / NaN = invalid) with intrinsics K."""
        t0 = time.perf_counter()
        depth = np.asarray(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f"depth must be H x W, got shape {depth.shape}")
        depth = np.where(np.isfinite(depth) & (depth >= self.depth_min) & (depth <= self.depth_max), depth, 0.0)
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        K = np.asarray(K, np.float64)
        h, w = depth.shape
        if self._blank is None or self._blank[0].shape[:2] != (h, w):
            # Tracking and fusion use depth only, but both APIs take a colour image too.
            self._blank = (np.zeros((h, w, 3), np.uint8), o3d.t.geometry.Image(o3c.Tensor(np.zeros((h, w, 3), np.float32))))
        blank, blank_o3d = self._blank
        tracked, fitness, rmse = True, 1.0, 0.0
        if self._started:
            model_depth = self._model.raycast(K, self._T, w, h).depth
            source = o3d.t.geometry.RGBDImage(blank_o3d, o3d.t.geometry.Image(o3c.Tensor(depth)))
            target = o3d.t.geometry.RGBDImage(blank_o3d, o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(model_depth))))
            try:
                res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                    source, target, o3c.Tensor(K), o3c.Tensor(np.eye(4)), 1.0, self.depth_max, self.criteria,
                    o3d.t.pipelines.odometry.Method.PointToPlane, self.loss)
            except RuntimeError:                         # "Singular 6x6 linear system": too little overlap
                tracked, fitness, rmse = False, 0.0, float("nan")
            else:
                delta = res.transformation.numpy()       # source (this frame) -> target (previous pose)
                # Open3D's fitness is over all pixels; relative to the valid ones it does not
                # punish a camera that sees little (close-ups, holes).
                fitness = float(res.fitness) / max(float((depth > 0).mean()), 1e-6)
                rmse = float(res.inlier_rmse)
                tracked = (bool(np.isfinite(delta).all()) and fitness >= self.min_fitness
                           and float(np.linalg.norm(delta[:3, 3])) <= self.max_step_m)
        if tracked:
            T = self._T @ delta if self._started else self._T
            try:
                self._model.integrate(SensorFrame(0, blank, depth, K, T))
            except FrameRejected:
                tracked = False              # no valid depth: nothing to track against or fuse
            else:
                self._T, self._started = T, True
        self.frames += 1
        self.lost += int(not tracked)
        return TrackResult(self._T.copy(), tracked, fitness, rmse, (time.perf_counter() - t0) * 1e3)
