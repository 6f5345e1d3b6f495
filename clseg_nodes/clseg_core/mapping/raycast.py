"""Reading the map back: the label lookup rule at map points and the labelled ray cast.

Reads the storage (`grid` slots, the `classes` top-k cache) and writes nothing.

Lookup rule: the nearest grid point to a point if it is labelled, else the labelled one of the 8
grid points around it with the largest trilinear weight. Not a trilinear blend of the 8
distributions: that would mix the classes of two objects at every boundary (and lower confidences
there artificially); the nearest voxel is what Kimera reads back, and it lets the lookup use the
cached top-3. Ray-cast pixels without a hit or without a labelled voxel get label 0 and
probability 0 (the thesis used 1/40 uniform there).

With the view's own measured depth (`measured_depth`, a hindsight or online label of a frame that
was recorded), a pixel is looked up at its measured point instead of the ray's hit, where that
point has a labelled voxel: the TSDF's zero crossing rounds corners and thin parts off and spreads
a surface by up to half a voxel at occluding edges, while the measured point lies on the surface
the pixel saw (tune rooms, 5 cm, + prior: 81.1 -> 81.8 % dense; docs/pseudo_labels.md). The ray
cast stays where there is no valid measured depth or no labelled voxel at its point.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from clseg_core.mapping.camera import RayCache
from clseg_core.mapping.classes import TOP_K, ClassTable
from clseg_core.mapping.grid import BlockGrid, gather

_CORNERS = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], np.int32)  # Open3D's order
_CORNERS_T = np.ascontiguousarray(_CORNERS.T)[:, :, None]       # axis x corner x 1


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


def lookup_rows(grid: BlockGrid, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                valid: np.ndarray | None = None) -> np.ndarray:
    """Row (int32, -1 = none) of points given in voxel units (map coordinates / voxel_size) by the
    lookup rule (module doc). valid: bool mask of the points to look up (the others get -1; they
    only need finite coordinates)."""
    if len(x) == 0 or grid.block_count == 0:
        return np.full(len(x), -1, np.int32)
    g = (np.rint(x).astype(np.int32), np.rint(y).astype(np.int32), np.rint(z).astype(np.int32))
    # The corners floor(p), floor(p) + 1 of the second pass lie within one voxel of rint(p).
    loc = grid.locator(g, margin=1)
    rows = grid.slot_rows(loc, *g)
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
        r8 = grid.slot_rows(loc, *(base.astype(np.int32) + _CORNERS_T).reshape(3, -1)).reshape(8, -1)
        w8[r8 < 0] = -1.0
        best = w8.argmax(0)                                     # first maximum: Open3D corner order
        rows[miss] = r8[best, np.arange(miss.size)]             # -1 when no corner is labelled
    if valid is not None:
        rows[~valid] = -1
    return rows


def _points(grid: BlockGrid, rays: RayCache, K: np.ndarray, T: np.ndarray, dz: np.ndarray) -> list[np.ndarray]:
    """Map points of the pixels at z-depth dz (H x W float32), in voxel units, one flat float32 array
    per axis: p_i = A_i0 * xc + A_i1 * yc + A_i2 * dz + o_i in this order (in place, one scratch)."""
    height, width = dz.shape
    xn, yn = rays.pixel_coords(K, width, height)
    xc = xn * dz
    yc = yn * dz
    A = (T[:3, :3] / grid.voxel_size).astype(np.float32)
    o = (T[:3, 3] / grid.voxel_size).astype(np.float32)
    tmp = np.empty_like(dz)
    p = []
    for i in range(3):                        # the 3 axes
        v = xc * A[i, 0]
        v += np.multiply(yc, A[i, 1], out=tmp)
        v += np.multiply(dz, A[i, 2], out=tmp)
        v += o[i]
        p.append(v.reshape(-1))
    return p


def raycast(grid: BlockGrid, classes: ClassTable, rays: RayCache, K: np.ndarray, T: np.ndarray, width: int,
            height: int, stride: int = 1, table: tuple[np.ndarray, np.ndarray] | None = None,
            measured_depth: np.ndarray | None = None, cast: bool = True) -> RaycastResult:
    """Labels, top-3 class distribution and depth of the map seen from T_map_camera T (see
    SemanticMap.raycast; K and T float64). measured_depth: the view's own depth (H x W metres, 0 or
    NaN = none) to look labels up at (module doc); the returned depth stays the ray cast's. cast
    False: no ray cast at all, only the measured points are read (pixels without a valid measured
    depth get no label; depth and hit_mask are all 0): about a sixth of the cost."""
    if not cast and measured_depth is None:
        raise ValueError("a read without the ray cast (cast=False) needs the view's measured depth")
    if measured_depth is not None and measured_depth.shape != (height, width):
        raise ValueError(f"measured depth is {measured_depth.shape[1]}x{measured_depth.shape[0]}, the view "
                         f"{width}x{height}: register and resize the depth to the colour image first")
    if stride > 1:
        Ks = K.copy()
        Ks[:2] /= stride                  # pixel u_s of the small image is pixel stride * u_s here
        small = raycast(grid, classes, rays, Ks, T, -(-width // stride), -(-height // stride), table=table,
                        measured_depth=None if measured_depth is None else measured_depth[::stride, ::stride],
                        cast=cast)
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
    if grid.block_count == 0:
        return RaycastResult(labels=np.zeros(hw, np.uint8), confidence=np.zeros(hw, np.float32),
                             top_k_ids=np.zeros((TOP_K,) + hw, np.uint8),
                             top_k_probs=np.zeros((TOP_K,) + hw, np.float32),
                             depth=np.zeros(hw, np.float32), hit_mask=np.zeros(hw, bool))
    depth = grid.ray_cast_depth(K, T, width, height) if cast else np.zeros(hw, np.float32)
    t1 = time.perf_counter()
    hit = depth > 0
    # Hit points o + depth * ray (Open3D's rays have z = 1, so t is the z-depth), over all pixels:
    # most hit in a mapped view, and that is cheaper than gathering the hits and scattering their
    # rows back; a pixel without a hit (depth 0) lands on the camera centre.
    if measured_depth is None:
        p = _points(grid, rays, K, T, depth)
        rows = lookup_rows(grid, p[0], p[1], p[2], valid=hit.reshape(-1))
    else:
        md = np.nan_to_num(np.asarray(measured_depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        measured = md > 0
        p = _points(grid, rays, K, T, np.where(measured, md, depth))
        rows = lookup_rows(grid, p[0], p[1], p[2], valid=(hit | measured).reshape(-1))
        back = np.flatnonzero((rows < 0) & (hit & measured).reshape(-1))   # no label at the measured point
        if back.size:
            q = _points(grid, rays, K, T, depth)
            rows[back] = lookup_rows(grid, q[0].take(back), q[1].take(back), q[2].take(back))
    t_ids, t_probs = (classes.top_ids, classes.top_probs) if table is None else table
    if t_ids.shape != classes.top_ids.shape or t_probs.shape != classes.top_probs.shape:
        raise ValueError(f"raycast table has shape {t_ids.shape} / {t_probs.shape}, the map's top-k cache "
                         f"{classes.top_ids.shape}: it was computed for another state of the map")
    rows[rows < 0] = t_ids.shape[1] - 1                         # the zero sentinel column
    top_ids = np.empty((TOP_K,) + hw, np.uint8)
    top_probs = np.empty((TOP_K,) + hw, np.float32)
    np.take(t_ids, rows, axis=1, out=top_ids.reshape(TOP_K, -1))
    gather(t_probs, rows, axis=1, out=top_probs.reshape(TOP_K, -1))
    res = RaycastResult(labels=top_ids[0].copy(), confidence=top_probs[0].copy(), top_k_ids=top_ids,
                        top_k_probs=top_probs, depth=depth, hit_mask=hit,
                        columns=rows.reshape(hw))
    res.raycast_ms = (t1 - t0) * 1e3
    res.lookup_ms = (time.perf_counter() - t1) * 1e3
    return res
