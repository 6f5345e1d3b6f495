"""Geometry storage of the map: Open3D's tensor VoxelBlockGrid and everything that must go through it.

Owns the grid (TSDF, weight, optional colour and the int32 ``slot`` attribute per voxel), its hash
map, the buffer-indexed block versions, and the Open3D calls on it (TSDF integration, depth ray
cast, which Open3D bundles with its storage) with their workarounds -- one place to look when Open3D
changes:

* every voxel carries ``slot`` (0 = no label yet, else row + 1 of the class table, `classes`).
  Because ``slot`` is a grid attribute, the hash map moves it with its block when it rehashes, so a
  buffer-index move (BRIEF trap 3) cannot scramble classes; the grid grows its hash map itself
  (`ensure_block_capacity`) and re-indexes its only buffer-indexed array (block versions);
* new blocks start at tsdf = +1, weight 0 (Open3D's buffers are not zeroed), so that the ray cast
  strides over unobserved voxels like over unallocated space;
* the ray cast's range-fragment buffer is grown up front (`ensure_fragments`, BRIEF trap 2), and the
  camera is moved by half a voxel so that Open3D's floor() sampling becomes a round().

Open3D stores TSDF samples at grid points: voxel (i, j, k) sits at ``(i, j, k) * voxel_size``.
Voxel order in the buffers (and in exported arrays): per block ``[z, y, x]`` (C order), i.e. voxel
``x + R*y + R*R*z`` (R = block_resolution), the order of Open3D's ray-cast ``index`` output.

The index arithmetic from integer grid points to buffer positions / class-table rows (`grid_lin`,
`locator`, `slot_rows`) lives here too: it is the layout of these buffers.
"""
from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import open3d.core as o3c
import torch  # only for index_select (a gather numpy lacks at speed)

from clseg_core.mapping.camera import rigid_inverse


def gather(a: np.ndarray, idx: np.ndarray, axis: int = 0, out: np.ndarray | None = None) -> np.ndarray:
    """np.take(a, idx, axis) for in-range int32/int64 indices (checked), optionally into `out`:
    torch's index_select, about 3x faster than numpy's take on int32 indices and 2x on float32
    tables (a vectorised gather; numpy converts to intp first). Not faster for uint8 tables."""
    t = torch.from_numpy(a)
    if out is None:
        return torch.index_select(t, axis, torch.from_numpy(idx)).numpy()
    torch.index_select(t, axis, torch.from_numpy(idx), out=torch.from_numpy(out))
    return out


class BlockGrid:
    """An Open3D VoxelBlockGrid with the map's attributes, its block versions and Open3D settings.

    truncation (voxels), depth_min / depth_max (m), weight_threshold and range_map_down_factor are
    the arguments of the Open3D calls made here; see SemanticMap for their meaning.
    """

    def __init__(self, voxel_size: float, block_resolution: int, block_count: int, integrate_color: bool,
                 truncation: float, depth_min: float, depth_max: float, weight_threshold: float,
                 range_map_down_factor: int) -> None:
        self.voxel_size = voxel_size
        self.block_resolution = block_resolution
        self.integrate_color = integrate_color
        self.truncation = truncation
        self.depth_min = depth_min
        self.depth_max = depth_max
        self.weight_threshold = weight_threshold
        self.range_map_down_factor = range_map_down_factor
        self.R3 = block_resolution ** 3
        names, dtypes, channels = ["tsdf", "weight", "slot"], [o3c.float32, o3c.float32, o3c.int32], [[1], [1], [1]]
        if integrate_color:
            names.append("color")
            dtypes.append(o3c.float32)
            channels.append([3])
        self.attr_names = names
        self.vbg = o3d.t.geometry.VoxelBlockGrid(names, dtypes, channels,  # type: ignore[arg-type]  # open3d stub: lists convert to SizeVector
                                                 voxel_size, block_resolution, block_count)
        self.hashmap = self.vbg.hashmap()
        cap = self.hashmap.capacity()
        self.block_version = np.zeros(cap, np.int64)    # last map version that touched each buffer slot
        self._frag_capacity = 0                          # ray-cast range fragments reserved (trap 2)
        self._keys_cache: tuple[int, int, o3c.Tensor] | None = None

    @property
    def block_count(self) -> int:
        return int(self.hashmap.size())

    @property
    def capacity(self) -> int:
        return int(self.hashmap.capacity())

    # ------------------------------------------------------------------ buffers

    def attr(self, name: str) -> np.ndarray:
        # A fresh numpy view of the grid's buffer: never keep one across calls, a rehash frees it.
        return self.vbg.attribute(name).numpy()

    def slot_flat(self) -> np.ndarray:
        return self.attr("slot").reshape(-1)

    def ensure_block_capacity(self, n_incoming: int) -> None:
        """Grow the hash map ourselves so neither our activate nor VBG.integrate's rehashes inside.

        Open3D's activate reserves when size + len(keys) > capacity even if every key already exists,
        and integrate activates again, hence the factor 2. Block versions are re-indexed here.
        """
        size, cap = self.hashmap.size(), self.hashmap.capacity()
        need = size + 2 * n_incoming
        if need <= cap:
            return
        new_cap = max(2 * cap, need)
        old_buf = self.hashmap.active_buf_indices().to(o3c.int64)
        old_keys = self.hashmap.key_tensor()[old_buf].numpy().copy()
        old_ver = self.block_version[old_buf.numpy()]
        self.hashmap.reserve(new_cap)
        self.block_version = np.zeros(self.hashmap.capacity(), np.int64)
        if len(old_keys):
            buf, mask = self.hashmap.find(o3c.Tensor(old_keys))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
            assert mask.numpy().all(), "blocks lost in rehash"
            self.block_version[buf.numpy().astype(np.int64)] = old_ver
        self._keys_cache = None

    def activate(self, keys: o3c.Tensor) -> tuple[np.ndarray, int]:
        """Activate block keys (capacity ensured first); initialise new blocks; return buffer indices."""
        self.ensure_block_capacity(int(keys.shape[0]))
        cap = self.hashmap.capacity()
        buf, new = self.hashmap.activate(keys)
        assert self.hashmap.capacity() == cap
        new = new.numpy()
        n_new = int(new.sum())
        if n_new:
            # Buffers are not guaranteed to be zero. Unobserved voxels get tsdf = +1 (weight 0): ray
            # casting then strides over them like over unallocated space instead of voxel by voxel.
            nb = buf.numpy()[new].astype(np.int64)
            for name in self.attr_names:
                self.attr(name)[nb] = 1.0 if name == "tsdf" else 0
            self._keys_cache = None
        buf, _ = self.hashmap.find(keys)
        return buf.numpy().astype(np.int64), n_new

    def blocks(self, keys: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(keys N x 3 int32, buffer indices N int64) of the given block keys that are in the grid
        (all active blocks when None), in the given order."""
        if keys is None:
            buf_t = self.hashmap.active_buf_indices().to(o3c.int64)
            return self.hashmap.key_tensor()[buf_t].numpy().copy(), buf_t.numpy()
        wanted = np.ascontiguousarray(np.asarray(keys, dtype=np.int32).reshape(-1, 3))
        if len(wanted) and self.block_count:
            b, found_t = self.hashmap.find(o3c.Tensor(wanted))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
            found = found_t.numpy()
            return wanted[found], b.numpy().astype(np.int64)[found]
        return wanted[:0], np.zeros(0, np.int64)

    def blocks_touched_since(self, version: int) -> np.ndarray:
        """Keys (N x 3 int32) of the blocks whose block version is after `version`."""
        buf = self.hashmap.active_buf_indices().to(o3c.int64)
        b = buf.numpy()
        sel = self.block_version[b] > version
        return self.hashmap.key_tensor()[buf].numpy()[sel].copy()

    def active_keys(self) -> o3c.Tensor:
        size = self.hashmap.size()
        if self._keys_cache is None or self._keys_cache[0] != size or self._keys_cache[1] != self.hashmap.capacity():
            buf = self.hashmap.active_buf_indices().to(o3c.int64)
            self._keys_cache = (size, self.hashmap.capacity(), self.hashmap.key_tensor()[buf].contiguous())
        return self._keys_cache[2]

    # ------------------------------------------------------------------ Open3D calls

    def integrate(self, depth: np.ndarray, K: np.ndarray, T: np.ndarray, color: np.ndarray | None,
                  version: int) -> tuple[o3c.Tensor | None, int]:
        """TSDF-integrate a depth image (H x W float32 m, 0 = invalid; color: H x W x 3 float32 0..1
        when the grid has colour) seen from T_map_camera T; stamp the touched blocks with `version`.
        Returns (the touched block keys, None when the frame touches none; the number of new blocks)."""
        Kt, Et = o3c.Tensor(K), o3c.Tensor(rigid_inverse(T))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        depth_img = o3d.t.geometry.Image(o3c.Tensor.from_numpy(depth))
        block_coords = self.vbg.compute_unique_block_coordinates(depth_img, Kt, Et, 1.0, self.depth_max,
                                                                 self.truncation)
        if block_coords.shape[0] == 0:      # valid pixels only off Open3D's 4x subsampling grid
            return None, 0
        buf, n_new = self.activate(block_coords)
        cap = self.hashmap.capacity()
        if color is not None:
            self.vbg.integrate(block_coords, depth_img, o3d.t.geometry.Image(o3c.Tensor.from_numpy(color)),
                               Kt, Et, 1.0, self.depth_max, self.truncation)
        else:
            self.vbg.integrate(block_coords, depth_img, Kt, Et, 1.0, self.depth_max, self.truncation)
        if self.hashmap.capacity() != cap:  # cannot happen given ensure_block_capacity; fail loudly if it does
            raise RuntimeError("VoxelBlockGrid rehashed during integrate; block versions are stale")
        self.block_version[buf] = version
        return block_coords, n_new

    def ray_cast_depth(self, K: np.ndarray, T: np.ndarray, width: int, height: int,
                       blocks: o3c.Tensor | None = None) -> np.ndarray:
        """Depth of the first surface along each pixel's ray (H x W float32 m, 0 = no hit) from
        T_map_camera T, against `blocks` (N x 3 int32 block keys) or every active block."""
        if self.block_count == 0:
            return np.zeros((height, width), np.float32)
        keys = self.active_keys() if blocks is None else blocks
        width_cast, height_cast = self.cast_size(width, height)
        self.ensure_fragments(int(keys.shape[0]), width_cast, height_cast)
        # Open3D samples the TSDF at the grid point *below* each ray sample (floor, not round), which
        # biases depth by up to a voxel along each axis; casting from a camera moved by +half a voxel
        # turns that floor into a round (t, the z-depth, is unchanged by the shift).
        T_cast = T.copy()
        T_cast[:3, 3] += 0.5 * self.voxel_size
        out = self.vbg.ray_cast(keys, o3c.Tensor(K), o3c.Tensor(rigid_inverse(T_cast)), width_cast, height_cast,  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
                                ["depth"], 1.0, self.depth_min, self.depth_max,
                                self.weight_threshold, self.truncation, self.range_map_down_factor)
        # No copy: the view keeps Open3D's output tensor (allocated for this call alone) alive.
        depth = out["depth"].numpy()[..., 0]
        return depth if (width_cast, height_cast) == (width, height) else depth[:height, :width]

    def cast_size(self, width: int, height: int) -> tuple[int, int]:
        """The size Open3D casts at for a width x height view: the next multiple of the range map's
        factor. At a size the factor does not divide, Open3D 0.20's cast can run forever (80x60 at
        factor 8: about one cast of two; 960x540: every run), presumably because the last rows read
        past the downsampled range map; ray_cast_depth crops the cast back, and since each pixel's ray
        is its own the pixels kept are the same."""
        f = self.range_map_down_factor
        return -(-width // f) * f, -(-height // f) * f

    def extract_mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Open3D's marching cubes over the voxels of weight >= weight_threshold: (vertices V x 3
        float32, triangles T x 3 int32, vertex normals V x 3 float32); all empty when there is no
        surface. Open3D 0.20 raises instead of returning an empty mesh when no vertex comes out
        ("Tensor has shape {0}" from setting the vertex attributes): that one error is the empty mesh."""
        empty = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float32)
        if self.block_count == 0:
            return empty
        _, buf = self.blocks()                      # the buffers of inactive slots hold anything
        if not (self.attr("weight")[buf] >= self.weight_threshold).any():
            return empty
        try:
            mesh = self.vbg.extract_triangle_mesh(self.weight_threshold)
        except RuntimeError as exc:
            if "has shape {0}" in str(exc):
                return empty
            raise
        v = mesh.vertex.positions.numpy()
        n = mesh.vertex.normals.numpy() if "normals" in mesh.vertex else np.zeros_like(v)
        return v, mesh.triangle.indices.numpy().astype(np.int32, copy=False), n

    def ensure_fragments(self, n_blocks: int, width: int, height: int) -> None:
        """Grow ray_cast's range-estimation fragment buffer before it could overflow (BRIEF trap 2).

        Open3D 0.20 reallocates it to exactly the count it needed and then overflows on the next
        call needing as many (seen as hangs / crashes). One projected block makes at most
        ceil(w_down/16) * ceil(h_down/16) fragments; we reserve twice that bound for n_blocks with a
        single ray_cast over copies of one block in front of the camera (one fragment each).
        """
        f = self.range_map_down_factor
        width, height = self.cast_size(width, height)
        per_block = math.ceil((width // f) / 16) * math.ceil((height // f) / 16)
        need = n_blocks * per_block
        if need < self._frag_capacity:
            return
        n = max(2 * need, 4096)
        bs = self.voxel_size * self.block_resolution
        # Far enough that the block spans <= 4 range-map pixels (one fragment), in front of the camera.
        kz = int(math.ceil(max(self.depth_min, 1.0, width * bs / (4.0 * f)) / bs)) + 1
        keys = o3c.Tensor(np.tile(np.array([[0, 0, kz]], np.int32), (n, 1)))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        K = o3c.Tensor(np.array([[width, 0, width / 2], [0, width, height / 2], [0, 0, 1.0]]))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            self.vbg.ray_cast(keys, K, o3c.Tensor(np.eye(4)), width, height, ["depth"], 1.0,  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
                              self.depth_min, max(self.depth_max, (kz + 2) * bs), self.weight_threshold,
                              self.truncation, f)
        self._frag_capacity = n

    # ------------------------------------------------------------------ index arithmetic

    def grid_lin(self, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        return buf * self.R3 + off, found

    def _block_buffers(self, bx: np.ndarray, by: np.ndarray, bz: np.ndarray) -> np.ndarray:
        """Hash-map buffer index (int64, -1 = not allocated) of many block keys.

        Queries come in bulk from one view, so they fall into a small box of block keys: look the
        box up once (a dense table) and index it, ~2x faster than one hash find per query.
        """
        lo = np.array([bx.min(), by.min(), bz.min()], np.int64)
        ext = np.array([bx.max(), by.max(), bz.max()], np.int64) - lo + 1
        if ext.prod() <= max(4096, len(bx) // 4):
            cells = (np.indices(tuple(ext)).reshape(3, -1).T + lo).astype(np.int32)
            cbuf, cfound = self.hashmap.find(o3c.Tensor(cells))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
            table = np.where(cfound.numpy(), cbuf.numpy().astype(np.int64), -1)
            return table[((bx - lo[0]) * ext[1] + (by - lo[1])) * ext[2] + (bz - lo[2])]
        keys = np.stack([bx, by, bz], 1).astype(np.int32)
        buf, found = self.hashmap.find(o3c.Tensor.from_numpy(keys))
        return np.where(found.numpy(), buf.numpy().astype(np.int64), -1)

    def locator(self, g: tuple[np.ndarray, np.ndarray, np.ndarray], margin: int) -> tuple:
        """What slot_rows needs to look up integer grid points within `margin` voxels of the points g.

        Queries come in bulk from one view, so they fall into a small box of block keys: look the box
        up once (one hash find per box cell) into a dense table of each block's first linear voxel
        index (-R^3 = not allocated) and index that, instead of one hash find per query; with the
        margin, one table serves both passes of the ray-cast lookup rule. A box too large for that (a
        huge map seen whole) falls back to one hash find per query.
        """
        res = self.block_resolution
        blo = [(int(a.min()) - margin) // res for a in g]           # floor division: block keys
        ext = [(int(a.max()) + margin) // res - b + 1 for a, b in zip(g, blo)]
        if ext[0] * ext[1] * ext[2] > max(4096, len(g[0]) // 4):
            return ("hash",)
        cells = (np.indices(ext).reshape(3, -1).T + np.array(blo)).astype(np.int32)
        cbuf, cfound = self.hashmap.find(o3c.Tensor(cells))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        # int32 where it fits: half the memory traffic of int64 in the index arithmetic.
        table = cbuf.numpy().astype(np.int32 if self.hashmap.capacity() * self.R3 < 2 ** 31 else np.int64)
        table *= self.R3
        table[~cfound.numpy()] = -self.R3        # absent: table + voxel offset < 0 for every voxel
        # Cell of block key b: ((b0 - blo0) * ext1 + (b1 - blo1)) * ext2 + b2 - blo2, i.e. the same
        # Horner form on the keys themselves minus one constant.
        first = (blo[0] * ext[1] + blo[1]) * ext[2] + blo[2]
        return ("box", table, ext, first)

    def slot_rows(self, loc: tuple, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray) -> np.ndarray:
        """Class-table row (int32, slot - 1; -1 = none) of integer grid points (int32, one array per
        axis), with a locator() made for them."""
        if loc[0] == "hash":
            lin, found = self.grid_lin(gx, gy, gz)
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
            lin = gather(table, cell)
            lin += off                            # < 0: block not allocated
        absent = lin < 0
        np.maximum(lin, 0, out=lin)               # any voxel: masked below
        rows = gather(self.slot_flat(), lin)
        rows -= 1                                 # slot 0 = no label -> row -1
        rows[absent] = -1
        return rows
