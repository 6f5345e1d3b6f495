"""Voxel semantic map: an Open3D VoxelBlockGrid TSDF plus per-voxel class probabilities (thesis 4.4).

Kimera-Semantics style fusion, ROS-free. SemanticMap is the facade the nodes, tools and tests use;
it owns the map's parameters, its version, and the order of the steps, and composes the parts:

* storage: `grid.BlockGrid` (geometry: Open3D's VoxelBlockGrid, the per-voxel ``slot`` link to the
  class table, block versions, Open3D workarounds) and `classes.ClassTable` (log-probabilities and
  their top-3 cache);
* integrate(): `admission` (input checks, pose-jump gate) -> `grid` (TSDF) -> `measurement`
  (pixel -> voxel association, kimera / confidence measurement models);
* queries: `raycast` (labels by the nearest-labelled-voxel rule), class_probabilities_at,
  labelled_mesh / export_mesh (`mesh`: the labelled mesh as arrays, its decimation); the
  hindsight refinement (`segments`, `priors`) reads a map from outside;
* replication / persistence: export_blocks / apply_blocks with `export.BlockExport`, save / load.

The module docstrings of those parts say what each convention is (voxel order, label space,
measurement models, lookup rule).

Not thread-safe: call integrate / raycast / apply_blocks / save from one thread.
"""
from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import open3d.core as o3c

from clseg_core.common.frames import SensorFrame
from clseg_core.mapping.admission import PoseGate, check_frame
from clseg_core.mapping.camera import RayCache
from clseg_core.mapping.classes import TOP_K, ClassTable
from clseg_core.mapping.export import BlockExport
from clseg_core.mapping.grid import BlockGrid
from clseg_core.mapping.mesh import LabelledMesh, decimate
from clseg_core.mapping.measurement import Z_OBJ_M, MeasurementModel, update_classes
from clseg_core.mapping.raycast import RaycastResult, lookup_rows, raycast
from clseg_core.common.nyu40 import NUM_CLASSES


@dataclass
class IntegrationStats:
    """What one integrate() call did; times in milliseconds."""

    version: int
    r_sub: int
    label_points: int = 0        # back-projected pixels that carried a class
    voxel_updates: int = 0       # (point, voxel) class updates applied
    new_blocks: int = 0
    new_label_voxels: int = 0
    geometry_ms: float = 0.0
    class_ms: float = 0.0
    total_ms: float = 0.0
    relocalised: bool = False    # this frame's pose jump was accepted (relocalise_after confirmations)


@dataclass
class MapStats:
    """Size of the map. 'voxels' are all voxels of allocated blocks; bytes are in use (not capacity)."""

    blocks: int
    voxels: int
    labeled_voxels: int
    block_capacity: int
    geometry_bytes: int          # tsdf + weight + slot (+ colour) of the allocated blocks
    label_bytes: int             # class table rows in use (log-probs + top-3 cache)
    reserved_bytes: int          # what is actually allocated (capacities of grid and table)
    total_bytes: int = 0
    bytes_per_voxel: float = 0.0
    bytes_per_labeled_voxel: int = 0
    geometry_bytes_per_voxel: int = 0


class SemanticMap:
    """TSDF + per-voxel class distribution map with Bayesian label fusion and ray-cast pseudo labels."""

    # The constructor's arguments but block_count, set from self.params in __init__.
    voxel_size: float
    block_resolution: int
    truncation: float
    depth_min: float
    depth_max: float
    r_sub: int | None
    th_net: float
    measurement_model: str
    p_meas: float
    confidence_weight: float
    label_band: int
    weight_threshold: float
    integrate_color: bool
    max_translation: float
    max_rotation_deg: float
    relocalise_after: int
    range_map_down_factor: int
    label_capacity: int

    def __init__(self, voxel_size: float = 0.05, block_resolution: int = 8, block_count: int = 1024,
                 truncation: float = 4.0, depth_min: float = 0.1, depth_max: float = 5.0,
                 r_sub: int | None = None, th_net: float = 0.0, measurement_model: str = "kimera",
                 p_meas: float = 0.8, confidence_weight: float = 1.0, label_band: int = 1,
                 weight_threshold: float = 1.0, integrate_color: bool = False,
                 max_translation: float = 0.5, max_rotation_deg: float = 30.0, relocalise_after: int = 5,
                 range_map_down_factor: int = 8, label_capacity: int = 16384) -> None:
        """voxel_size: metres.
        block_resolution: voxels per block edge. 8, not Open3D's 16: its ray cast jumps one block
        length through unallocated space, and 16 x 5 cm = 80 cm jumps over the +-truncation surface
        band (40 cm) often enough to lose ~6 % of the hits (measured); 8 is also faster to ray-cast
        and integrate. BRIEF trap 2 (the range-fragment buffer overflow that 16 avoided) is handled
        for any resolution by growing that buffer up front (BlockGrid.ensure_fragments).
        block_count: initial hash-map capacity in blocks; grows (rehash) when exceeded.
        truncation: TSDF truncation in voxels. r_sub: pixel subsampling of the class update, None =
        eq. 4.4 with Z_OBJ_M. th_net: minimum network confidence for a pixel's class to be fused.
        label_band: voxels updated on each side of the surface along the ray.
        weight_threshold: minimum TSDF weight (observations) of a ray-cast hit.
        max_translation / max_rotation_deg: pose-jump limits between consecutive accepted frames.
        relocalise_after: a pose jump is accepted (as the localiser's relocalisation) once this many
        consecutive frames confirm it, i.e. jumped and then moved within the limits from one to the
        next; the frames before that are rejected. 0 = never accept a jump.
        range_map_down_factor: Open3D ray_cast's range-map subsampling. label_capacity: initial rows
        of the class table (grows by doubling).
        """
        self.model = MeasurementModel(measurement_model, p_meas, confidence_weight)
        if r_sub is not None and int(r_sub) < 1:
            raise ValueError(f"r_sub must be >= 1 or None, got {r_sub}")
        if voxel_size <= 0 or block_resolution < 1 or truncation <= 0 or label_band < 0:
            raise ValueError("voxel_size, block_resolution and truncation must be positive, label_band >= 0")
        self.params: dict[str, Any] = dict(
            voxel_size=float(voxel_size), block_resolution=int(block_resolution), block_count=int(block_count),
            truncation=float(truncation), depth_min=float(depth_min), depth_max=float(depth_max),
            r_sub=None if r_sub is None else int(r_sub), th_net=float(th_net),
            measurement_model=measurement_model, p_meas=float(p_meas),
            confidence_weight=float(confidence_weight), label_band=int(label_band),
            weight_threshold=float(weight_threshold), integrate_color=bool(integrate_color),
            max_translation=float(max_translation), max_rotation_deg=float(max_rotation_deg),
            relocalise_after=int(relocalise_after), range_map_down_factor=int(range_map_down_factor), label_capacity=int(label_capacity))
        for k, v in self.params.items():
            if k != "block_count":            # block_count is the live count (property)
                setattr(self, k, v)
        self.num_classes = NUM_CLASSES
        self._rays = RayCache()
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Empty the map (geometry, classes, version, pose reference)."""
        self.grid = BlockGrid(self.voxel_size, self.block_resolution, max(16, self.params["block_count"]),
                              self.integrate_color, self.truncation, self.depth_min, self.depth_max,
                              self.weight_threshold, self.range_map_down_factor)
        self.classes = ClassTable(self.label_capacity)
        self.gate = PoseGate(self.max_translation, self.max_rotation_deg, self.relocalise_after)
        self._version = 0
        self.last_blocks: o3c.Tensor | None = None  # block coordinates the last integrated frame touched

    @property
    def version(self) -> int:
        """Number of frames integrated (after apply_blocks: the source map's version)."""
        return self._version

    @property
    def last_pose(self) -> np.ndarray | None:
        """T_map_camera of the last accepted frame (the pose-jump reference), None after reset/load."""
        return None if self.gate.last_pose is None else self.gate.last_pose.copy()

    def reset_pose_reference(self) -> None:
        """Forget the previous pose, e.g. after a relocalisation, so the next frame is not a 'pose jump'."""
        self.gate.last_pose = None

    @property
    def block_count(self) -> int:
        return self.grid.block_count

    @property
    def voxel_count(self) -> int:
        return self.block_count * self.grid.R3

    @property
    def labeled_voxel_count(self) -> int:
        return self.classes.n_rows

    def stats(self) -> MapStats:
        """Voxel / block counts and memory in bytes (total and per voxel)."""
        geo_pv = 4 + 4 + 4 + (12 if self.integrate_color else 0)
        lab_pv = NUM_CLASSES * 4 + TOP_K * (1 + 4)
        geo = self.voxel_count * geo_pv
        lab = self.classes.n_rows * lab_pv
        reserved = self.grid.capacity * self.grid.R3 * geo_pv + self.classes.capacity * lab_pv  # buffers allocated
        total = geo + lab
        return MapStats(blocks=self.block_count, voxels=self.voxel_count, labeled_voxels=self.classes.n_rows,
                        block_capacity=self.grid.capacity, geometry_bytes=geo, label_bytes=lab,
                        reserved_bytes=int(reserved), total_bytes=total,
                        bytes_per_voxel=total / max(1, self.voxel_count), bytes_per_labeled_voxel=lab_pv,
                        geometry_bytes_per_voxel=geo_pv)

    def r_sub_for(self, fx: float) -> int:
        """The class-update pixel step for focal length fx (eq. 4.4 unless r_sub was given)."""
        if self.r_sub is not None:
            return self.r_sub
        return max(1, int(round(self.voxel_size * fx / Z_OBJ_M)))

    # ------------------------------------------------------------------ integration

    def integrate(self, frame: SensorFrame, labels: np.ndarray | None = None,
                  top_k_ids: np.ndarray | None = None, top_k_probs: np.ndarray | None = None) -> IntegrationStats:
        """Fuse one RGB-D frame (geometry) and, when given, its per-pixel classes into the map.

        labels: H x W uint8 class ids (0 = no class). top_k_ids / top_k_probs: k x H x W network
        top-k classes and softmax probabilities, or k x h x w on a coarser grid covering the image
        (sampled nearest) (needed by the 'confidence' model and by th_net;
        with the 'kimera' model top_k_ids[0] is the label when labels is None). frame.labels (ground
        truth) is never used implicitly. Raises FrameRejected before touching the map.
        """
        t0 = time.perf_counter()
        depth = check_frame(frame, labels, top_k_ids, top_k_probs, self.measurement_model, self.th_net,
                            self.depth_min, self.depth_max)
        relocalised = self.gate.check(np.asarray(frame.T_map_camera, dtype=np.float64))
        K = np.asarray(frame.K, dtype=np.float64)
        T = np.asarray(frame.T_map_camera, dtype=np.float64)
        r = self.r_sub_for(K[0, 0])
        stats = IntegrationStats(version=self._version + 1, r_sub=r, relocalised=relocalised)

        # --- geometry (Open3D)
        color = (np.ascontiguousarray(frame.color, dtype=np.float32) * np.float32(1.0 / 255.0)
                 if self.integrate_color else None)
        block_coords, stats.new_blocks = self.grid.integrate(depth, K, T, color, stats.version)
        if block_coords is None:
            stats.total_ms = (time.perf_counter() - t0) * 1e3
            self._version = stats.version
            self.gate.accept(T)
            return stats
        self.last_blocks = block_coords  # the blocks this frame touched (a ray-cast set, see raycast_depth)
        t1 = time.perf_counter()
        stats.geometry_ms = (t1 - t0) * 1e3

        # --- classes
        if labels is not None or top_k_ids is not None:
            stats.label_points, stats.voxel_updates, stats.new_label_voxels = update_classes(
                self.grid, self.classes, self.model, self._rays, depth, K, T, r, labels, top_k_ids, top_k_probs,
                self.th_net, self.label_band, self.voxel_size)
        stats.class_ms = (time.perf_counter() - t1) * 1e3
        self._version = stats.version
        self.gate.accept(T)
        stats.total_ms = (time.perf_counter() - t0) * 1e3
        return stats

    # ------------------------------------------------------------------ queries

    def raycast_depth(self, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
                      blocks: o3c.Tensor | None = None) -> np.ndarray:
        """Only the depth of the first surface along each pixel's ray (H x W float32 m, 0 = no hit):
        what tracking needs, without the class lookup of `raycast`. blocks: cast against these block
        coordinates only (N x 3 int32, e.g. `last_blocks`, the blocks the last integrated frame touched,
        as Open3D's own SLAM model does) instead of every active block."""
        return self.grid.ray_cast_depth(np.asarray(K, dtype=np.float64), np.asarray(T_map_camera, dtype=np.float64),
                                        width, height, blocks)

    def raycast(self, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
                stride: int = 1, table: tuple[np.ndarray, np.ndarray] | None = None,
                measured_depth: np.ndarray | None = None, cast: bool = True) -> RaycastResult:
        """Render labels, top-3 class distribution and depth of the map from a camera pose.

        Open3D's ray_cast gives the depth of the first zero crossing (rendering only depth: its
        'index'/'interp_ratio' outputs cost ~35 % more ray-cast time here than our own lookup);
        the hit point is rebuilt as o + depth * ray and looked up with the nearest-labelled-voxel rule.
        stride > 1 casts one ray per stride x stride pixels (the top-left one) and repeats its result
        over the cell: ~stride^2 times cheaper, labels blockier by up to stride - 1 pixels.
        table: (top_ids, top_probs) laid out like the map's own top-3 cache (TOP_K x rows + 1, zero
        sentinel column last) to read instead of it, e.g. a hindsight refinement (segments.refine)
        computed for this map as it is now.
        measured_depth: the view's own depth (H x W metres, 0 / NaN = none): labels are looked up at
        the measured points where those have a labelled voxel (clseg_core.mapping.raycast). cast False
        (with measured_depth): read the measured points only, without Open3D's ray cast.
        """
        return raycast(self.grid, self.classes, self._rays, np.asarray(K, dtype=np.float64),
                       np.asarray(T_map_camera, dtype=np.float64), width, height, stride, table, measured_depth,
                       cast)

    def class_probabilities_at(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(labels uint8, distributions N x NUM_CLASSES float32) at map points, with the ray-cast
        lookup rule; label 0 and an all-zero distribution where there is no labelled voxel."""
        x = np.asarray(points, dtype=np.float32).reshape(-1, 3) * np.float32(1.0 / self.voxel_size)
        rows = lookup_rows(self.grid, x[:, 0], x[:, 1], x[:, 2])
        has = rows >= 0
        probs = np.zeros((len(rows), NUM_CLASSES), np.float32)
        labels = np.zeros(len(rows), np.uint8)
        if has.any():
            probs[has], labels[has] = self.classes.distributions(rows[has])
        return labels, probs

    # ------------------------------------------------------------------ replication / persistence

    def blocks_touched_since(self, version: int) -> np.ndarray:
        """Keys (N x 3 int32) of the blocks integrated or applied after map version `version`."""
        return self.grid.blocks_touched_since(version)

    def export_blocks(self, keys: np.ndarray | None = None, as_stored: bool = False) -> BlockExport:
        """The state of the given blocks (all when None; keys not in the map are left out), for
        apply_blocks / save / a MapBlockUpdate (see BlockExport). as_stored: the class table's log
        values as they are, not normalised again: a copy of this map in another process then ray-casts
        bit for bit like it (on a replica they are normalised already, up to rounding; on a map that
        integrates, up to a per-row constant, which the lookups ignore)."""
        keys, buf = self.grid.blocks(keys)
        R = self.block_resolution
        slots = self.grid.attr("slot")[buf].reshape(len(buf), R ** 3)  # not -1: numpy cannot infer it for 0 blocks
        lv = np.flatnonzero(slots > 0)
        return BlockExport(block_keys=keys.astype(np.int32),
                           tsdf=self.grid.attr("tsdf")[buf][..., 0].copy(),
                           weight=self.grid.attr("weight")[buf][..., 0].copy(),
                           color=self.grid.attr("color")[buf].copy() if self.integrate_color else None,
                           label_voxels=lv.astype(np.int64),
                           label_logp=self._label_logp(slots.reshape(-1)[lv].astype(np.int64) - 1, as_stored),
                           version=self._version, voxel_size=self.voxel_size, block_resolution=R,
                           num_classes=NUM_CLASSES)

    def _label_logp(self, rows: np.ndarray, as_stored: bool) -> np.ndarray:
        return self.classes.logp[rows].copy() if as_stored else self.classes.normalised_logp(rows)

    def apply_blocks(self, update: BlockExport | Mapping[str, np.ndarray]) -> None:
        """Overwrite / create the blocks of an export_blocks() result (e.g. from another process;
        also in its plain-array form)."""
        if not isinstance(update, BlockExport):
            update = BlockExport.from_arrays(update)
        if not np.isclose(update.voxel_size, self.voxel_size) \
                or update.block_resolution != self.block_resolution \
                or update.num_classes != NUM_CLASSES:
            raise ValueError("block update comes from a map with another voxel size, block resolution or class set")
        keys = np.ascontiguousarray(np.asarray(update.block_keys, np.int32).reshape(-1, 3))
        version = update.version
        if len(keys) == 0:
            self._version = max(self._version, version)
            return
        buf, _ = self.grid.activate(o3c.Tensor(keys))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        self.grid.attr("tsdf")[buf] = np.asarray(update.tsdf, np.float32)[..., None]
        self.grid.attr("weight")[buf] = np.asarray(update.weight, np.float32)[..., None]
        if self.integrate_color:
            if update.color is not None:
                self.grid.attr("color")[buf] = np.asarray(update.color, np.float32)
            else:
                self.grid.attr("color")[buf] = 0
        lv = np.asarray(update.label_voxels, np.int64)
        if lv.size:
            R3 = self.grid.R3
            lin = buf[lv // R3] * R3 + lv % R3
            n_before = self.classes.n_rows
            rows, _ = self.classes.rows_for(self.grid.slot_flat(), lin)
            logp = np.asarray(update.label_logp, np.float32)
            # An update carries every labelled voxel of the blocks it touched, most of them unchanged since
            # the last one: only new and changed rows need their top-k cache again (a third of a replica's
            # time per update went to recomputing all of them; the same values either way).
            changed = (rows >= n_before) | (self.classes.logp[rows] != logp).any(1)
            rows = rows[changed]
            self.classes.logp[rows] = logp[changed]
            self.classes.mark_changed(rows)
        self.grid.block_version[buf] = version
        self._version = max(self._version, version)

    def save(self, path: str | Path) -> Path:
        """Write the whole map (parameters included) to an .npz that load() reads back."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        data: dict[str, Any] = dict(self.export_blocks())
        data["params_json"] = np.array(json.dumps(self.params))
        np.savez(path, **data)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "SemanticMap":
        """A map from save(); its version is the saved one, it has no pose reference."""
        with np.load(Path(path), allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        m = cls(**json.loads(str(data.pop("params_json"))))   # apply_blocks grows the capacities once
        m.apply_blocks(data)
        return m

    def labelled_mesh(self, max_triangles: int = 0) -> LabelledMesh:
        """The map's surface as a labelled triangle mesh (arrays, see mesh.LabelledMesh): Open3D's
        marching cubes over the voxels observed at least weight_threshold times, each vertex labelled
        with the argmax class by the ray-cast lookup rule (class_probabilities_at; 0 = no labelled
        voxel near), decimated to at most max_triangles triangles (0 = all; mesh.decimate). Empty
        (no triangles) when the map has no surface yet."""
        vertices, triangles, normals = self.grid.extract_mesh()
        labels, _ = self.class_probabilities_at(vertices)
        mesh = LabelledMesh(vertices, triangles, normals, labels, len(triangles))
        return decimate(mesh, int(max_triangles), self.voxel_size)

    def export_mesh(self, path: str | Path, max_triangles: int = 0) -> tuple[int, int]:
        """labelled_mesh() as PLY, vertices coloured by argmax class (NYU40 palette; black = no
        label). Returns (vertices, triangles); ValueError when the map has no surface to mesh."""
        if self.block_count == 0:
            raise ValueError("the map is empty: nothing to mesh")
        m = self.labelled_mesh(max_triangles)
        if len(m) == 0:
            raise ValueError("no voxel is observed often enough (weight_threshold) for a surface")
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3c.Tensor(m.vertices)  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        mesh.vertex.normals = o3c.Tensor(m.normals)  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        mesh.vertex.colors = o3c.Tensor(m.colors.astype(np.float32) / 255.0)  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        mesh.triangle.indices = o3c.Tensor(m.triangles)  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        if not o3d.t.io.write_triangle_mesh(str(path), mesh):  # type: ignore[arg-type]  # open3d stub: str is accepted
            raise OSError(f"could not write {path}")
        return len(m.vertices), len(m.triangles)
