"""Voxel semantic map: an Open3D VoxelBlockGrid TSDF plus per-voxel class probabilities (thesis 4.4).

Kimera-Semantics style fusion, ROS-free. Geometry is Open3D's tensor ``VoxelBlockGrid`` (TSDF
integration, ray casting, marching cubes); the classes live next to it:

* every voxel of the grid carries an int32 attribute ``slot`` (0 = no label yet, else row + 1 of
  the class table). Because ``slot`` is a grid attribute, the hash map moves it with its block when
  it rehashes, so a buffer-index move (BRIEF trap 3) cannot scramble classes; the map grows its hash
  map itself (``_ensure_block_capacity``) and re-indexes its only buffer-indexed array (block versions);
* the class table is a compact numpy array ``(labelled voxels, NUM_CLASSES)`` of log-probabilities
  (up to a per-row constant), plus a cache of each row's top-3 class ids and probabilities that is
  refreshed for the rows an integration touched, so a ray cast gathers 3 ids + 3 probabilities per
  pixel instead of 41 floats. Only voxels near observed surfaces get a row: ~12 B per allocated
  voxel + 179 B per labelled voxel instead of 170 B per allocated voxel for a dense table.

Class 0 ("unlabeled") is not part of the distribution: its log-probability is -inf, pixels labelled
0 (or >= NUM_CLASSES, e.g. 255 = ignore) bring no class evidence, and ray-cast pixels without a hit
or without a labelled voxel get label 0 and probability 0 (the thesis used 1/40 uniform there).

Measurement models (per observation, in log space; a constant shared by all classes cancels in the
normalisation, so each observation is a scatter-add on 1 or k entries):

* ``kimera``: one-hot label with probability ``p_meas`` (0.8), the rest spread uniformly over the 39
  other classes -- Kimera-Semantics' likelihood matrix;
* ``confidence``: the network's top-k softmax probabilities tempered by ``confidence_weight`` w,
  ``log p = w * log(prob)``; classes outside the top-k share the remaining mass uniformly. With
  k = 1, w = 1 and prob = p_meas it is exactly the kimera update.

Voxel association: a back-projected pixel (every r_sub-th, eq. 4.4) at map point p with unit ray
direction d updates the voxels nearest to ``p + j * voxel_size * d``, j in ``-label_band..label_band``.
Open3D stores TSDF samples at grid points: voxel (i, j, k) sits at ``(i, j, k) * voxel_size``.

Ray-cast label lookup: the nearest grid point to the hit if it is labelled, else the labelled one of
the 8 grid points around the hit with the largest trilinear weight. Not a trilinear blend of the 8
distributions: that would mix the classes of two objects at every boundary (and lower confidences
there artificially); the nearest voxel is what Kimera reads back, and it lets the lookup use the
cached top-3.

Voxel order in exported arrays: per block ``[z, y, x]`` (C order), i.e. voxel ``x + R*y + R*R*z``
(R = block_resolution), the order of Open3D's buffers and of its ray-cast ``index`` output.

Not thread-safe: call integrate / raycast / apply_blocks / save from one thread.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c
import torch  # only for index_add_ (a scatter-add numpy lacks at speed)

from clseg_core.frames import SensorFrame
from clseg_core.geometry import rigid_error
from clseg_core.nyu40 import NUM_CLASSES, PALETTE

# Z_obj of thesis eq. 4.4 (r_sub = d_voxel * f_x / Z_obj): the farthest depth at which
# neighbouring sampled pixels must still land at most one voxel apart. The thesis quotes 5 m and
# "5 at 5 cm"; that needs ~5.8 m at f_x = 577 (0.05 * 577 / 5 = 5.77), so we use 6 m:
# round(0.05 * 585 / 6) = round(4.875) = 5 for the Kinect at 640x480, 2 at 320x240 (f_x = 292.5).
Z_OBJ_M = 6.0

TOP_K = 3
MEASUREMENT_MODELS = ("kimera", "confidence")
_NUM_REAL = NUM_CLASSES - 1          # classes 1..40
_PROB_EPS = 1e-6
_CORNERS = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.int32)  # Open3D's order
_CORNERS_T = np.ascontiguousarray(_CORNERS.T)[:, :, None]       # axis x corner x 1


def _gather(a: np.ndarray, idx: np.ndarray, axis: int = 0, out: np.ndarray | None = None) -> np.ndarray:
    """np.take(a, idx, axis) for in-range int32/int64 indices (checked), optionally into `out`:
    torch's index_select, about 3x faster than numpy's take on int32 indices and 2x on float32
    tables (a vectorised gather; numpy converts to intp first). Not faster for uint8 tables."""
    t = torch.from_numpy(a)
    if out is None:
        return torch.index_select(t, axis, torch.from_numpy(idx)).numpy()
    torch.index_select(t, axis, torch.from_numpy(idx), out=torch.from_numpy(out))
    return out


class FrameRejected(ValueError):
    """The frame was not integrated; the map is unchanged.

    kind: a short code a caller can act on: ``depth``, ``size``, ``intrinsics``, ``pose``,
    ``pose_jump``; reason: the human-readable explanation.
    """

    def __init__(self, reason: str, kind: str = "invalid") -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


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
class RaycastResult:
    """Per-pixel ray-cast of the map. labels/top_k_ids are 0 and probabilities 0 where no label."""

    labels: np.ndarray           # H x W uint8, argmax class
    confidence: np.ndarray       # H x W float32, probability of that class
    top_k_ids: np.ndarray        # k x H x W uint8
    top_k_probs: np.ndarray      # k x H x W float32
    depth: np.ndarray            # H x W float32 metres, 0 = no hit
    hit_mask: np.ndarray         # H x W bool, the ray hit a surface
    raycast_ms: float = 0.0      # Open3D ray_cast
    lookup_ms: float = 0.0       # class lookup
    columns: np.ndarray | None = None  # H x W int32 column of the top-k table each pixel read (the
                                       # last, zero sentinel column where no label): index per-row
                                       # arrays laid out like the table, e.g. Refinement.segment_conf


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


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    R = T[:3, :3]
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def _rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


class SemanticMap:
    """TSDF + per-voxel class distribution map with Bayesian label fusion and ray-cast pseudo labels."""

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
        for any resolution by growing that buffer up front (_ensure_fragments).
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
        if measurement_model not in MEASUREMENT_MODELS:
            raise ValueError(f"measurement_model must be one of {MEASUREMENT_MODELS}, got {measurement_model!r}")
        if not 1.0 / _NUM_REAL < p_meas < 1.0:
            raise ValueError(f"p_meas must be in (1/{_NUM_REAL}, 1), got {p_meas}")
        if r_sub is not None and int(r_sub) < 1:
            raise ValueError(f"r_sub must be >= 1 or None, got {r_sub}")
        if voxel_size <= 0 or block_resolution < 1 or truncation <= 0 or label_band < 0:
            raise ValueError("voxel_size, block_resolution and truncation must be positive, label_band >= 0")
        self.params = dict(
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
        self._R3 = self.block_resolution ** 3
        self._kimera_delta = math.log(self.p_meas) - math.log((1.0 - self.p_meas) / (_NUM_REAL - 1))
        self._ray_cache: dict = {}
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Empty the map (geometry, classes, version, pose reference)."""
        names, dtypes, channels = ["tsdf", "weight", "slot"], [o3c.float32, o3c.float32, o3c.int32], [[1], [1], [1]]
        if self.integrate_color:
            names.append("color"), dtypes.append(o3c.float32), channels.append([3])
        self._attr_names = names
        self._vbg = o3d.t.geometry.VoxelBlockGrid(names, dtypes, channels, self.voxel_size,
                                                  self.block_resolution, max(16, self.params["block_count"]))
        self._hm = self._vbg.hashmap()
        cap = self._hm.capacity()
        self._block_version = np.zeros(cap, np.int64)   # last map version that touched each buffer slot
        self._frag_capacity = 0                          # ray-cast range fragments reserved (trap 2)
        self._alloc_label_table(self.label_capacity)
        self._n_slots = 0
        self._version = 0
        self._last_pose: np.ndarray | None = None
        self._jump_track: tuple[np.ndarray, int] | None = None  # (last pose of a jumped track, its length)
        self._keys_cache: tuple[int, int, o3c.Tensor] | None = None
        self.last_blocks: o3c.Tensor | None = None  # block coordinates the last integrated frame touched

    @property
    def version(self) -> int:
        """Number of frames integrated (after apply_blocks: the source map's version)."""
        return self._version

    @property
    def last_pose(self) -> np.ndarray | None:
        """T_map_camera of the last accepted frame (the pose-jump reference), None after reset/load."""
        return None if self._last_pose is None else self._last_pose.copy()

    def reset_pose_reference(self) -> None:
        """Forget the previous pose, e.g. after a relocalisation, so the next frame is not a 'pose jump'."""
        self._last_pose = None

    @property
    def block_count(self) -> int:
        return int(self._hm.size())

    @property
    def voxel_count(self) -> int:
        return self.block_count * self._R3

    @property
    def labeled_voxel_count(self) -> int:
        return self._n_slots

    def stats(self) -> MapStats:
        """Voxel / block counts and memory in bytes (total and per voxel)."""
        geo_pv = 4 + 4 + 4 + (12 if self.integrate_color else 0)
        lab_pv = NUM_CLASSES * 4 + TOP_K * (1 + 4)
        geo = self.voxel_count * geo_pv
        lab = self._n_slots * lab_pv
        reserved = self._hm.capacity() * self._R3 * geo_pv + self._logp.shape[0] * lab_pv  # buffers allocated
        total = geo + lab
        return MapStats(blocks=self.block_count, voxels=self.voxel_count, labeled_voxels=self._n_slots,
                        block_capacity=int(self._hm.capacity()), geometry_bytes=geo, label_bytes=lab,
                        reserved_bytes=int(reserved), total_bytes=total,
                        bytes_per_voxel=total / max(1, self.voxel_count), bytes_per_labeled_voxel=lab_pv,
                        geometry_bytes_per_voxel=geo_pv)

    def r_sub_for(self, fx: float) -> int:
        """The class-update pixel step for focal length fx (eq. 4.4 unless r_sub was given)."""
        if self.r_sub is not None:
            return self.r_sub
        return max(1, int(round(self.voxel_size * fx / Z_OBJ_M)))

    # ------------------------------------------------------------------ buffers

    def _attr(self, name: str) -> np.ndarray:
        # A fresh numpy view of the grid's buffer: never keep one across calls, a rehash frees it.
        return self._vbg.attribute(name).numpy()

    def _slot_flat(self) -> np.ndarray:
        return self._attr("slot").reshape(-1)

    def _ensure_block_capacity(self, n_incoming: int) -> None:
        """Grow the hash map ourselves so neither our activate nor VBG.integrate's rehashes inside.

        Open3D's activate reserves when size + len(keys) > capacity even if every key already exists,
        and integrate activates again, hence the factor 2. Block versions are re-indexed here.
        """
        size, cap = self._hm.size(), self._hm.capacity()
        need = size + 2 * n_incoming
        if need <= cap:
            return
        new_cap = max(2 * cap, need)
        old_buf = self._hm.active_buf_indices().to(o3c.int64)
        old_keys = self._hm.key_tensor()[old_buf].numpy().copy()
        old_ver = self._block_version[old_buf.numpy()]
        self._hm.reserve(new_cap)
        self._block_version = np.zeros(self._hm.capacity(), np.int64)
        if len(old_keys):
            buf, mask = self._hm.find(o3c.Tensor(old_keys))
            assert mask.numpy().all(), "blocks lost in rehash"
            self._block_version[buf.numpy().astype(np.int64)] = old_ver
        self._keys_cache = None

    def _activate(self, keys: o3c.Tensor) -> tuple[np.ndarray, int]:
        """Activate block keys (capacity ensured first); initialise new blocks; return buffer indices."""
        self._ensure_block_capacity(int(keys.shape[0]))
        cap = self._hm.capacity()
        buf, new = self._hm.activate(keys)
        assert self._hm.capacity() == cap
        new = new.numpy()
        n_new = int(new.sum())
        if n_new:
            # Buffers are not guaranteed to be zero. Unobserved voxels get tsdf = +1 (weight 0): ray
            # casting then strides over them like over unallocated space instead of voxel by voxel.
            nb = buf.numpy()[new].astype(np.int64)
            for name in self._attr_names:
                self._attr(name)[nb] = 1.0 if name == "tsdf" else 0
            self._keys_cache = None
        buf, _ = self._hm.find(keys)
        return buf.numpy().astype(np.int64), n_new

    def _alloc_label_table(self, cap: int, keep: int = 0) -> None:
        """(Re)allocate the class table for cap rows, keeping the first `keep` rows.

        The top-k cache is class-major (TOP_K x cap + 1) with a zero sentinel column at the end, so
        that row -1 ("no label") gathers id 0 / probability 0 without masking.
        """
        logp = np.zeros((cap, NUM_CLASSES), np.float32)
        ids = np.zeros((TOP_K, cap + 1), np.uint8)
        probs = np.zeros((TOP_K, cap + 1), np.float32)
        if keep:
            logp[:keep] = self._logp[:keep]
            ids[:, :keep] = self._top_ids[:, :keep]
            probs[:, :keep] = self._top_probs[:, :keep]
        self._logp, self._top_ids, self._top_probs = logp, ids, probs
        self._dirty = np.zeros(cap, bool)

    def _ensure_label_capacity(self, n: int) -> None:
        cap = self._logp.shape[0]
        if n > cap:
            self._alloc_label_table(max(2 * cap, n), keep=self._n_slots)

    def _rows_for(self, lin: np.ndarray) -> tuple[np.ndarray, int]:
        """Class-table rows of linear voxel indices, creating rows (uniform prior) for new voxels."""
        slot_flat = self._slot_flat()
        s = slot_flat[lin]
        new = s == 0
        n_new = 0
        if new.any():
            new_lin = np.unique(lin[new])
            n_new = int(new_lin.size)
            first = self._n_slots
            self._ensure_label_capacity(first + n_new)
            slot_flat[new_lin] = np.arange(first + 1, first + n_new + 1, dtype=np.int32)
            self._logp[first:first + n_new] = -math.log(_NUM_REAL)
            self._logp[first:first + n_new, 0] = -np.inf
            self._n_slots += n_new
            s = slot_flat[lin]
        return s.astype(np.int64) - 1, n_new

    def _refresh_rows(self, rows: np.ndarray) -> None:
        """Recompute the top-k cache of class-table rows (and keep their log values bounded).

        Rows hold log-probabilities up to a per-row constant; normalising here would cost a second
        pass over 41 floats a row, so only rows whose maximum drifted above 1e3 are re-based.
        The top-k search packs each probability with its class id into one int32 (probabilities are
        >= 0, so their float bits sort like ints; the 6 low mantissa bits carry the id): a top-k is
        then k vectorised max passes instead of a (slow) per-row sort.
        """
        if rows.size == 0:
            return
        G = np.ascontiguousarray(self._logp[rows].T)            # C x n: reductions run along rows
        m = G.max(0)
        E = np.exp(G - m)
        tot = E.sum(0)
        E /= tot
        key = (E.view(np.int32) & np.int32(~63)) | np.arange(NUM_CLASSES, dtype=np.int32)[:, None]
        for j in range(TOP_K):
            best = key.max(0)
            self._top_ids[j, rows] = (best & 63).astype(np.uint8)
            self._top_probs[j, rows] = (best & np.int32(~63)).view(np.float32)
            if j + 1 < TOP_K:
                np.putmask(key, key == best, -1)
        big = m > 1e3
        if big.any():
            self._logp[rows[big]] -= (m[big] + np.log(tot[big]))[:, None]

    def _grid_lin(self, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear index into the grid buffers of integer grid points (one int32 array per axis; SoA
        because numpy is much faster on flat arrays than on N x 3 ones), and which points exist."""
        n = len(gx)
        if n == 0 or self.block_count == 0:
            return np.zeros(n, np.int64), np.zeros(n, bool)
        res = self.block_resolution
        if res & (res - 1) == 0:                  # power of two: shift / mask (floor for negatives too)
            sh, mask = res.bit_length() - 1, res - 1
            bx, by, bz = gx >> sh, gy >> sh, gz >> sh
            off = ((gz & mask) * res + (gy & mask)) * res + (gx & mask)
        else:
            bx, by, bz = gx // res, gy // res, gz // res
            off = ((gz - bz * res) * res + (gy - by * res)) * res + (gx - bx * res)
        buf = self._block_buffers(bx, by, bz)
        found = buf >= 0
        return buf * self._R3 + off, found

    def _block_buffers(self, bx: np.ndarray, by: np.ndarray, bz: np.ndarray) -> np.ndarray:
        """Hash-map buffer index (int64, -1 = not allocated) of many block keys.

        Queries come in bulk from one view, so they fall into a small box of block keys: look the
        box up once (a dense table) and index it, ~2x faster than one hash find per query.
        """
        lo = np.array([bx.min(), by.min(), bz.min()], np.int64)
        ext = np.array([bx.max(), by.max(), bz.max()], np.int64) - lo + 1
        if ext.prod() <= max(4096, len(bx) // 4):
            cells = (np.indices(tuple(ext)).reshape(3, -1).T + lo).astype(np.int32)
            cbuf, cfound = self._hm.find(o3c.Tensor(cells))
            table = np.where(cfound.numpy(), cbuf.numpy().astype(np.int64), -1)
            return table[((bx - lo[0]) * ext[1] + (by - lo[1])) * ext[2] + (bz - lo[2])]
        keys = np.stack([bx, by, bz], 1).astype(np.int32)
        buf, found = self._hm.find(o3c.Tensor.from_numpy(keys))
        return np.where(found.numpy(), buf.numpy().astype(np.int64), -1)

    def _grid_locator(self, g: tuple[np.ndarray, np.ndarray, np.ndarray], margin: int) -> tuple:
        """What _grid_rows needs to look up integer grid points within `margin` voxels of the points g.

        Queries come in bulk from one view, so they fall into a small box of block keys: look the box
        up once (one hash find per box cell) into a dense table of each block's first linear voxel
        index (-R^3 = not allocated) and index that, instead of one hash find per query; with the
        margin, one table serves both passes of _point_rows. A box too large for that (a huge map
        seen whole) falls back to one hash find per query.
        """
        res = self.block_resolution
        blo = [(int(a.min()) - margin) // res for a in g]           # floor division: block keys
        ext = [(int(a.max()) + margin) // res - b + 1 for a, b in zip(g, blo)]
        if ext[0] * ext[1] * ext[2] > max(4096, len(g[0]) // 4):
            return ("hash",)
        cells = (np.indices(ext).reshape(3, -1).T + np.array(blo)).astype(np.int32)
        cbuf, cfound = self._hm.find(o3c.Tensor(cells))
        # int32 where it fits: half the memory traffic of int64 in the index arithmetic.
        table = cbuf.numpy().astype(np.int32 if self._hm.capacity() * self._R3 < 2 ** 31 else np.int64)
        table *= self._R3
        table[~cfound.numpy()] = -self._R3        # absent: table + voxel offset < 0 for every voxel
        # Cell of block key b: ((b0 - blo0) * ext1 + (b1 - blo1)) * ext2 + b2 - blo2, i.e. the same
        # Horner form on the keys themselves minus one constant.
        first = (blo[0] * ext[1] + blo[1]) * ext[2] + blo[2]
        return ("box", table, ext, first)

    def _grid_rows(self, loc: tuple, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray) -> np.ndarray:
        """Class-table row (int32, -1 = none) of integer grid points (int32, one array per axis), with
        a _grid_locator() made for them."""
        if loc[0] == "hash":
            lin, found = self._grid_lin(gx, gy, gz)
            lin[~found] = -1
        else:
            _, table, ext, first = loc
            res = self.block_resolution
            # In place, int32 (Python-int operands keep the dtype): few and small temporaries.
            if res & (res - 1) == 0:              # power of two: shift / mask (floor for negatives too)
                sh, m = res.bit_length() - 1, res - 1
                cell = gx >> sh
                cell *= ext[1]
                cell += gy >> sh
                cell *= ext[2]
                cell += gz >> sh
                off = gz & m
                off *= res
                off += gy & m
                off *= res
                off += gx & m
            else:
                bx, by, bz = gx // res, gy // res, gz // res
                cell = (bx * ext[1] + by) * ext[2] + bz
                off = ((gz - bz * res) * res + (gy - by * res)) * res + (gx - bx * res)
            cell -= first
            lin = _gather(table, cell)
            lin += off                            # < 0: block not allocated
        absent = lin < 0
        np.maximum(lin, 0, out=lin)               # any voxel: masked below
        rows = _gather(self._slot_flat(), lin)
        rows -= 1                                 # slot 0 = no label -> row -1
        rows[absent] = -1
        return rows

    def _point_rows(self, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                    valid: np.ndarray | None = None) -> np.ndarray:
        """Row (int32, -1 = none) of points given in voxel units (map coordinates / voxel_size): the
        nearest grid point if it is labelled, else the labelled one of the 8 grid points around the
        point with the largest trilinear weight (the ray-cast lookup rule). valid: bool mask of the
        points to look up (the others get -1; they only need finite coordinates)."""
        if len(x) == 0 or self.block_count == 0:
            return np.full(len(x), -1, np.int32)
        g = tuple(np.rint(a).astype(np.int32) for a in (x, y, z))
        # The corners floor(p), floor(p) + 1 of the second pass lie within one voxel of rint(p).
        loc = self._grid_locator(g, margin=1)
        rows = self._grid_rows(loc, *g)
        todo = rows < 0
        if valid is not None:
            todo &= valid
        miss = np.flatnonzero(todo)
        if miss.size:                             # few (1-5 %): 3 x 8 x M arrays, corner k in row k
            p = np.stack([a.take(miss) for a in (x, y, z)])[:, None, :]          # 3 x 1 x M
            base = np.floor(p)
            up = p - base                                           # weight of the upper corner per axis
            w = np.where(_CORNERS_T > 0, up, 1.0 - up)              # 3 x 8 x M, float32 as p
            w8 = w[0] * w[1] * w[2]                                 # (wx * wy) * wz, as prod() did
            r8 = self._grid_rows(loc, *(base.astype(np.int32) + _CORNERS_T).reshape(3, -1)).reshape(8, -1)
            w8[r8 < 0] = -1.0
            best = w8.argmax(0)                                     # first maximum: Open3D corner order
            rows[miss] = r8[best, np.arange(miss.size)]             # -1 when no corner is labelled
        if valid is not None:
            rows[~valid] = -1
        return rows

    def _active_keys(self) -> o3c.Tensor:
        size = self._hm.size()
        if self._keys_cache is None or self._keys_cache[0] != size or self._keys_cache[1] != self._hm.capacity():
            buf = self._hm.active_buf_indices().to(o3c.int64)
            self._keys_cache = (size, self._hm.capacity(), self._hm.key_tensor()[buf].contiguous())
        return self._keys_cache[2]

    def _ensure_fragments(self, n_blocks: int, width: int, height: int) -> None:
        """Grow ray_cast's range-estimation fragment buffer before it could overflow (BRIEF trap 2).

        Open3D 0.20 reallocates it to exactly the count it needed and then overflows on the next
        call needing as many (seen as hangs / crashes). One projected block makes at most
        ceil(w_down/16) * ceil(h_down/16) fragments; we reserve twice that bound for n_blocks with a
        single ray_cast over copies of one block in front of the camera (one fragment each).
        """
        f = self.range_map_down_factor
        per_block = math.ceil((width // f) / 16) * math.ceil((height // f) / 16)
        need = n_blocks * per_block
        if need < self._frag_capacity:
            return
        n = max(2 * need, 4096)
        bs = self.voxel_size * self.block_resolution
        # Far enough that the block spans <= 4 range-map pixels (one fragment), in front of the camera.
        kz = int(math.ceil(max(self.depth_min, 1.0, width * bs / (4.0 * f)) / bs)) + 1
        keys = o3c.Tensor(np.tile(np.array([[0, 0, kz]], np.int32), (n, 1)))
        K = o3c.Tensor(np.array([[width, 0, width / 2], [0, width, height / 2], [0, 0, 1.0]]))
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            self._vbg.ray_cast(keys, K, o3c.Tensor(np.eye(4)), width, height, ["depth"], 1.0,
                               self.depth_min, max(self.depth_max, (kz + 2) * bs), self.weight_threshold,
                               self.truncation, f)
        self._frag_capacity = n

    # ------------------------------------------------------------------ integration

    def _validate(self, frame: SensorFrame, labels: np.ndarray | None, top_k_ids: np.ndarray | None,
                  top_k_probs: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """(depth in metres (invalid = 0), whether a confirmed pose jump is accepted) of an
        acceptable frame, else FrameRejected. Touches nothing but the pose-jump bookkeeping (see
        relocalise_after)."""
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
            shape = np.shape(top_k_ids)
            if (len(shape) != 3 or not (1 <= shape[1] <= h and 1 <= shape[2] <= w)
                    or np.shape(top_k_probs) != shape):
                raise FrameRejected(f"top-k shapes {np.shape(top_k_ids)} / {np.shape(top_k_probs)} do not "
                                    f"fit depth {h}x{w} (expected k x h x w with h <= {h}, w <= {w})", "size")
        if self.measurement_model == "confidence" and labels is not None and top_k_probs is None:
            raise ValueError("the 'confidence' measurement model needs top_k_ids / top_k_probs")
        if self.th_net > 0 and labels is not None and top_k_probs is None:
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
        d[(d < self.depth_min) | (d > self.depth_max)] = 0.0
        if not (d > 0).any():
            raise FrameRejected(f"no valid depth in [{self.depth_min}, {self.depth_max}] m", "depth")
        relocalised = False
        if self._last_pose is not None:
            dt, dr = self._motion(self._last_pose, T)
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
        return np.ascontiguousarray(d, dtype=np.float32), relocalised

    @staticmethod
    def _motion(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
        return float(np.linalg.norm(Tb[:3, 3] - Ta[:3, 3])), _rotation_angle_deg(Ta[:3, :3], Tb[:3, :3])

    def _within_limits(self, Ta: np.ndarray, Tb: np.ndarray) -> bool:
        dt, dr = self._motion(Ta, Tb)
        return dt <= self.max_translation and dr <= self.max_rotation_deg

    def _rays(self, K: np.ndarray, h: int, w: int, r: int) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame rays (z = 1) and their lengths of the subsampled pixel grid, cached."""
        key = (h, w, r, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        hit = self._ray_cache.get(key)
        if hit is None:
            v, u = np.mgrid[0:h:r, 0:w:r].astype(np.float32)
            rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            hit = (rays.astype(np.float32), np.linalg.norm(rays, axis=-1).astype(np.float32))
            self._cache_put(key, hit)
        return hit

    def _cache_put(self, key: tuple, value: object) -> None:
        if len(self._ray_cache) >= 8:      # a few camera models at most; drop all when it changes often
            self._ray_cache.clear()
        self._ray_cache[key] = value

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
        depth, relocalised = self._validate(frame, labels, top_k_ids, top_k_probs)
        K = np.asarray(frame.K, dtype=np.float64)
        T = np.asarray(frame.T_map_camera, dtype=np.float64)
        h, w = depth.shape
        r = self.r_sub_for(K[0, 0])
        stats = IntegrationStats(version=self._version + 1, r_sub=r, relocalised=relocalised)

        # --- geometry (Open3D)
        Kt, Et = o3c.Tensor(K), o3c.Tensor(_rigid_inverse(T))
        depth_img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(depth))
        block_coords = self._vbg.compute_unique_block_coordinates(depth_img, Kt, Et, 1.0, self.depth_max,
                                                                  self.truncation)
        if block_coords.shape[0] == 0:      # valid pixels only off Open3D's 4x subsampling grid
            stats.total_ms = (time.perf_counter() - t0) * 1e3
            self._version = stats.version
            self._last_pose = T.copy()
            return stats
        self.last_blocks = block_coords  # the blocks this frame touched (a ray-cast set, see raycast_depth)
        buf, stats.new_blocks = self._activate(block_coords)
        cap = self._hm.capacity()
        if self.integrate_color:
            color = np.ascontiguousarray(frame.color, dtype=np.float32) * np.float32(1.0 / 255.0)
            self._vbg.integrate(block_coords, depth_img, o3d.t.geometry.Image(o3c.Tensor.from_numpy(color)),
                                Kt, Et, 1.0, self.depth_max, self.truncation)
        else:
            self._vbg.integrate(block_coords, depth_img, Kt, Et, 1.0, self.depth_max, self.truncation)
        if self._hm.capacity() != cap:  # cannot happen given _ensure_block_capacity; fail loudly if it does
            raise RuntimeError("VoxelBlockGrid rehashed during integrate; block versions are stale")
        self._block_version[buf] = stats.version
        t1 = time.perf_counter()
        stats.geometry_ms = (t1 - t0) * 1e3

        # --- classes
        if labels is not None or top_k_ids is not None:
            self._update_classes(depth, K, T, r, labels, top_k_ids, top_k_probs, stats)
        stats.class_ms = (time.perf_counter() - t1) * 1e3
        self._version = stats.version
        self._last_pose = T.copy()
        stats.total_ms = (time.perf_counter() - t0) * 1e3
        return stats

    def _update_classes(self, depth: np.ndarray, K: np.ndarray, T: np.ndarray, r: int,
                        labels: np.ndarray | None, top_k_ids: np.ndarray | None,
                        top_k_probs: np.ndarray | None, stats: IntegrationStats) -> None:
        h, w = depth.shape
        rays, ray_len = self._rays(K, h, w, r)
        z = depth[::r, ::r]
        valid = z > 0
        ids = probs = None
        if top_k_ids is not None:
            # A top-k grid coarser than the depth image is sampled nearest (as cv2.INTER_NEAREST
            # would upsample it), so the segmentation node can publish it at its own resolution.
            hp, wp = np.shape(top_k_ids)[1:]
            pick = np.ix_(np.arange(0, h, r) * hp // h, np.arange(0, w, r) * wp // w)
            ids = np.asarray(top_k_ids)[:, pick[0], pick[1]]
            probs = np.asarray(top_k_probs, dtype=np.float32)[:, pick[0], pick[1]]
        lab = np.asarray(labels)[::r, ::r] if labels is not None else ids[0]
        valid &= (lab > 0) & (lab < NUM_CLASSES)                   # 0 = unlabeled, >= 41 e.g. 255 = ignore
        if self.th_net > 0:
            valid &= probs[0] >= self.th_net
        n = int(valid.sum())
        stats.label_points = n
        if n == 0:
            return
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        ray_c = rays[valid]                                         # N x 3, z = 1
        p = (ray_c * z[valid][:, None]) @ R.T + t                   # map points
        d = (ray_c / ray_len[valid][:, None]) @ R.T                 # unit ray directions
        band = np.arange(-self.label_band, self.label_band + 1, dtype=np.float32) * np.float32(self.voxel_size)
        q = p[None, :, :] + band[:, None, None] * d[None, :, :]    # B x N x 3
        g = np.rint(q.reshape(-1, 3) * np.float32(1.0 / self.voxel_size)).astype(np.int32).T
        lin, found = self._grid_lin(g[0], g[1], g[2])
        lin = lin[found]
        obs = np.tile(np.arange(n), len(band))[found]              # observation (pixel) of each update
        if lin.size == 0:
            return
        rows, stats.new_label_voxels = self._rows_for(lin)
        stats.voxel_updates = int(lin.size)
        flat = torch.from_numpy(self._logp).view(-1)            # shares memory with the table
        C = NUM_CLASSES
        if self.measurement_model == "kimera":
            cls = lab[valid].astype(np.int64)[obs]
            idx = torch.from_numpy(rows * C + cls)
            flat.index_add_(0, idx, torch.full((idx.numel(),), self._kimera_delta, dtype=torch.float32))
        else:
            k = ids.shape[0]
            pid = ids[:, valid].astype(np.int64)                    # k x N
            pp = np.clip(probs[:, valid], _PROB_EPS, 1.0)
            rest = np.clip(1.0 - pp.sum(0), _PROB_EPS, 1.0)
            q_rest = rest / max(1, _NUM_REAL - k)                   # mass of each class outside the top-k
            delta = (self.confidence_weight * (np.log(pp) - np.log(q_rest)[None, :])).astype(np.float32)
            bad = (pid <= 0) | (pid >= NUM_CLASSES)                 # "unlabeled" / ignore: no evidence
            delta[bad] = 0.0
            pid[bad] = 0
            for j in range(k):
                flat.index_add_(0, torch.from_numpy(rows * C + pid[j][obs]), torch.from_numpy(delta[j][obs]))
        self._dirty[rows] = True
        touched = np.flatnonzero(self._dirty[:self._n_slots])
        self._dirty[touched] = False
        self._refresh_rows(touched)

    # ------------------------------------------------------------------ queries

    def _pixel_coords(self, K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image coordinates (u - cx) / fx per column (1 x W) and (v - cy) / fy per row
        (H x 1), float32, cached: broadcast, they stand for the H x W grids at a fraction of the
        memory traffic."""
        key = ("px", width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        hit = self._ray_cache.get(key)
        if hit is None:
            hit = (((np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :],
                   ((np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None])
            self._cache_put(key, hit)
        return hit

    def raycast_depth(self, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
                      blocks: o3c.Tensor | None = None) -> np.ndarray:
        """Only the depth of the first surface along each pixel's ray (H x W float32 m, 0 = no hit):
        what tracking needs, without the class lookup of `raycast`. blocks: cast against these block
        coordinates only (N x 3 int32, e.g. `last_blocks`, the blocks the last integrated frame touched,
        as Open3D's own SLAM model does) instead of every active block."""
        K = np.asarray(K, dtype=np.float64)
        T = np.asarray(T_map_camera, dtype=np.float64)
        if self.block_count == 0:
            return np.zeros((height, width), np.float32)
        keys = self._active_keys() if blocks is None else blocks
        self._ensure_fragments(int(keys.shape[0]), width, height)
        # Open3D samples the TSDF at the grid point *below* each ray sample (floor, not round), which
        # biases depth by up to a voxel along each axis; casting from a camera moved by +half a voxel
        # turns that floor into a round (t, the z-depth, is unchanged by the shift).
        T_cast = T.copy()
        T_cast[:3, 3] += 0.5 * self.voxel_size
        out = self._vbg.ray_cast(keys, o3c.Tensor(K), o3c.Tensor(_rigid_inverse(T_cast)), width, height,
                                 ["depth"], 1.0, self.depth_min, self.depth_max,
                                 self.weight_threshold, self.truncation, self.range_map_down_factor)
        # No copy: the view keeps Open3D's output tensor (allocated for this call alone) alive.
        return out["depth"].numpy()[..., 0]

    def raycast(self, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
                stride: int = 1, table: tuple[np.ndarray, np.ndarray] | None = None) -> RaycastResult:
        """Render labels, top-3 class distribution and depth of the map from a camera pose.

        Open3D's ray_cast gives the depth of the first zero crossing (rendering only depth: its
        'index'/'interp_ratio' outputs cost ~35 % more ray-cast time here than our own lookup);
        the hit point is rebuilt as o + depth * ray and looked up with the nearest-labelled-voxel rule.
        stride > 1 casts one ray per stride x stride pixels (the top-left one) and repeats its result
        over the cell: ~stride^2 times cheaper, labels blockier by up to stride - 1 pixels.
        table: (top_ids, top_probs) laid out like the map's own top-3 cache (TOP_K x rows + 1, zero
        sentinel column last) to read instead of it, e.g. a hindsight refinement (map_segments.refine)
        computed for this map as it is now.
        """
        K = np.asarray(K, dtype=np.float64)
        T = np.asarray(T_map_camera, dtype=np.float64)
        if stride > 1:
            Ks = K.copy()
            Ks[:2] /= stride                  # pixel u_s of the small image is pixel stride * u_s here
            small = self.raycast(Ks, T, -(-width // stride), -(-height // stride), table=table)
            t_up = time.perf_counter()

            def up(a: np.ndarray) -> np.ndarray:
                return np.repeat(np.repeat(a, stride, -2), stride, -1)[..., :height, :width].copy()
            out = RaycastResult(labels=up(small.labels), confidence=up(small.confidence),
                                top_k_ids=up(small.top_k_ids), top_k_probs=up(small.top_k_probs),
                                depth=up(small.depth), hit_mask=up(small.hit_mask), raycast_ms=small.raycast_ms,
                                columns=None if small.columns is None else up(small.columns))
            out.lookup_ms = small.lookup_ms + (time.perf_counter() - t_up) * 1e3
            return out
        t0 = time.perf_counter()
        hw = (height, width)
        if self.block_count == 0:
            return RaycastResult(labels=np.zeros(hw, np.uint8), confidence=np.zeros(hw, np.float32),
                                 top_k_ids=np.zeros((TOP_K,) + hw, np.uint8),
                                 top_k_probs=np.zeros((TOP_K,) + hw, np.float32),
                                 depth=np.zeros(hw, np.float32), hit_mask=np.zeros(hw, bool))
        depth = self.raycast_depth(K, T, width, height)
        t1 = time.perf_counter()
        hit = depth > 0
        # Hit points o + depth * ray (Open3D's rays have z = 1, so t is the z-depth), in voxel units:
        # p_i = A_i0 * xc + A_i1 * yc + A_i2 * dz + o_i in float32, in this order (in place, one scratch).
        # Over all pixels: most hit in a mapped view, and that is cheaper than gathering the hits and
        # scattering their rows back; a pixel without a hit (depth 0) lands on the camera centre.
        xn, yn = self._pixel_coords(K, width, height)
        dz = depth
        xc = xn * dz
        yc = yn * dz
        A = (T[:3, :3] / self.voxel_size).astype(np.float32)
        o = (T[:3, 3] / self.voxel_size).astype(np.float32)
        tmp = np.empty_like(dz)
        p = []
        for i in range(3):                        # the 3 axes
            v = xc * A[i, 0]
            v += np.multiply(yc, A[i, 1], out=tmp)
            v += np.multiply(dz, A[i, 2], out=tmp)
            v += o[i]
            p.append(v.reshape(-1))
        rows = self._point_rows(*p, valid=hit.reshape(-1))
        t_ids, t_probs = (self._top_ids, self._top_probs) if table is None else table
        if t_ids.shape != self._top_ids.shape or t_probs.shape != self._top_probs.shape:
            raise ValueError(f"raycast table has shape {t_ids.shape} / {t_probs.shape}, the map's top-k cache "
                             f"{self._top_ids.shape}: it was computed for another state of the map")
        rows[rows < 0] = t_ids.shape[1] - 1                         # the zero sentinel column
        top_ids = np.empty((TOP_K,) + hw, np.uint8)
        top_probs = np.empty((TOP_K,) + hw, np.float32)
        np.take(t_ids, rows, axis=1, out=top_ids.reshape(TOP_K, -1))
        _gather(t_probs, rows, axis=1, out=top_probs.reshape(TOP_K, -1))
        res = RaycastResult(labels=top_ids[0].copy(), confidence=top_probs[0].copy(), top_k_ids=top_ids,
                            top_k_probs=top_probs, depth=depth, hit_mask=hit,
                            columns=rows.reshape(hw))
        res.raycast_ms = (t1 - t0) * 1e3
        res.lookup_ms = (time.perf_counter() - t1) * 1e3
        return res

    def class_probabilities_at(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(labels uint8, distributions N x NUM_CLASSES float32) at map points, with the ray-cast
        lookup rule; label 0 and an all-zero distribution where there is no labelled voxel."""
        x = np.asarray(points, dtype=np.float32).reshape(-1, 3) * np.float32(1.0 / self.voxel_size)
        rows = self._point_rows(x[:, 0], x[:, 1], x[:, 2])
        has = rows >= 0
        probs = np.zeros((len(rows), NUM_CLASSES), np.float32)
        labels = np.zeros(len(rows), np.uint8)
        if has.any():
            lp = self._logp[rows[has]]
            lp = lp - lp.max(1, keepdims=True)
            e = np.exp(lp)
            probs[has] = e / e.sum(1, keepdims=True)
            labels[has] = self._top_ids[0, rows[has]]
        return labels, probs

    def _normalised_logp(self, rows: np.ndarray) -> np.ndarray:
        lp = self._logp[rows].astype(np.float64)
        m = lp.max(1, keepdims=True)
        return (lp - (m + np.log(np.exp(lp - m).sum(1, keepdims=True)))).astype(np.float32)

    # ------------------------------------------------------------------ replication / persistence

    def blocks_touched_since(self, version: int) -> np.ndarray:
        """Keys (N x 3 int32) of the blocks integrated or applied after map version `version`."""
        buf = self._hm.active_buf_indices().to(o3c.int64)
        b = buf.numpy()
        sel = self._block_version[b] > version
        return self._hm.key_tensor()[buf].numpy()[sel].copy()

    def export_blocks(self, keys: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The state of the given blocks (all when None) as plain arrays, for apply_blocks / save.

        block_keys N x 3 int32; tsdf, weight N x R x R x R float32 ([n, z, y, x]); color N x R x R x R x 3
        (0..255, when the map has colour); label_voxels M int64 = n * R^3 + z * R^2 + y * R + x (n =
        row in block_keys); label_logp M x NUM_CLASSES float32 normalised log-probabilities; version,
        voxel_size, block_resolution, num_classes as 0-d arrays. Keys not in the map are left out.
        """
        if keys is None:
            buf_t = self._hm.active_buf_indices().to(o3c.int64)
            keys = self._hm.key_tensor()[buf_t].numpy().copy()
            buf = buf_t.numpy()
        else:
            keys = np.ascontiguousarray(np.asarray(keys, dtype=np.int32).reshape(-1, 3))
            if len(keys) and self.block_count:
                b, found = self._hm.find(o3c.Tensor(keys))
                found = found.numpy()
                keys, buf = keys[found], b.numpy().astype(np.int64)[found]
            else:
                keys, buf = keys[:0], np.zeros(0, np.int64)
        R = self.block_resolution
        out = {"block_keys": keys.astype(np.int32),
               "tsdf": self._attr("tsdf")[buf][..., 0].copy(),
               "weight": self._attr("weight")[buf][..., 0].copy()}
        if self.integrate_color:
            out["color"] = self._attr("color")[buf].copy()
        slots = self._attr("slot")[buf].reshape(len(buf), R ** 3)  # not -1: numpy cannot infer it for 0 blocks
        lv = np.flatnonzero(slots > 0)
        out["label_voxels"] = lv.astype(np.int64)
        out["label_logp"] = self._normalised_logp(slots.reshape(-1)[lv].astype(np.int64) - 1)
        out["version"] = np.array(self._version, np.int64)
        out["voxel_size"] = np.array(self.voxel_size)
        out["block_resolution"] = np.array(R, np.int64)
        out["num_classes"] = np.array(NUM_CLASSES, np.int64)
        return out

    def apply_blocks(self, update: dict[str, np.ndarray]) -> None:
        """Overwrite / create the blocks of an export_blocks() result (e.g. from another process)."""
        if not np.isclose(float(update["voxel_size"]), self.voxel_size) \
                or int(update["block_resolution"]) != self.block_resolution \
                or int(update["num_classes"]) != NUM_CLASSES:
            raise ValueError("block update comes from a map with another voxel size, block resolution or class set")
        keys = np.ascontiguousarray(np.asarray(update["block_keys"], np.int32).reshape(-1, 3))
        version = int(update["version"])
        if len(keys) == 0:
            self._version = max(self._version, version)
            return
        buf, _ = self._activate(o3c.Tensor(keys))
        self._attr("tsdf")[buf] = np.asarray(update["tsdf"], np.float32)[..., None]
        self._attr("weight")[buf] = np.asarray(update["weight"], np.float32)[..., None]
        if self.integrate_color:
            if "color" in update:
                self._attr("color")[buf] = np.asarray(update["color"], np.float32)
            else:
                self._attr("color")[buf] = 0
        lv = np.asarray(update["label_voxels"], np.int64)
        if lv.size:
            lin = buf[lv // self._R3] * self._R3 + lv % self._R3
            rows, _ = self._rows_for(lin)
            self._logp[rows] = np.asarray(update["label_logp"], np.float32)
            self._refresh_rows(rows)
        self._block_version[buf] = version
        self._version = max(self._version, version)

    def save(self, path: str | Path) -> Path:
        """Write the whole map (parameters included) to an .npz that load() reads back."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        data = self.export_blocks()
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

    def export_mesh(self, path: str | Path) -> tuple[int, int]:
        """Marching-cubes mesh (PLY) with vertices coloured by argmax class (NYU40 palette; black =
        no label). Returns (vertices, triangles)."""
        if self.block_count == 0:
            raise ValueError("the map is empty: nothing to mesh")
        mesh = self._vbg.extract_triangle_mesh(self.weight_threshold)
        v = mesh.vertex.positions.numpy()
        labels, _ = self.class_probabilities_at(v)
        mesh.vertex.colors = o3c.Tensor((PALETTE[labels].astype(np.float32) / 255.0).reshape(-1, 3))
        if not o3d.t.io.write_triangle_mesh(str(path), mesh):
            raise OSError(f"could not write {path}")
        return int(len(v)), int(mesh.triangle.indices.shape[0])
