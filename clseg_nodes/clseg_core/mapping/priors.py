"""A structural prior from gravity for the hindsight refinement (`segments`): which segments are
floor, ceiling or wall.

Structural prior (``prior_strength`` nats, 6 by default; 0 = off; each class's share of it
``prior_floor`` / ``prior_ceiling`` / ``prior_wall``, 1 / 1 / 0 by default): with the map's up axis (``up``;
REP 103: ``map`` z is up), horizontal segments facing up (TSDF normals point into the observed free
space) at the lowest such height with at least ``floor_min_area`` m^2 support ``floor``, facing down
at the highest such height ``ceiling``, vertical segments of at least ``wall_min_area`` m^2 and a
vertical extent of at least ``wall_min_height`` m support ``wall``. It is added to the segment's
log-distribution of its split rows (`segments`, step 5) whose points fit the structure (a floor's or
ceiling's within ``level_band_m`` of its height, a wall's facing sideways: a segment can grow round a
smoothly rounded corner), never a hard overwrite: a row flips to the structural class only if its
evidence for that class times e^(prior_strength x share) beats its best class.
Assumptions (say when they do not hold): the up axis is known to within ``horizontal_tol_deg``; the
lowest large upward surface is the floor (the map has seen some floor); walls are planar and
vertical; a large wardrobe front or door with some wall votes can be taken for wall.

Owns only that geometric judgement (segment normals, heights, areas -> a class indicator per
segment); `segments` finds the segments and weighs the prior in (``prior_strength``).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from clseg_core.common.nyu40 import NUM_CLASSES, class_id

if TYPE_CHECKING:
    from clseg_core.mapping.segments import RefineConfig

L_WALL, L_FLOOR, L_CEILING = class_id("wall"), class_id("floor"), class_id("ceiling")


def structural_prior(pts: np.ndarray, nrm: np.ndarray, seg: np.ndarray, counts: np.ndarray, voxel: float,
                     config: RefineConfig, found: dict[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """(n_seg x C: the structural class each segment supports, weighted by prior_floor / prior_ceiling /
    prior_wall (1 = the full prior_strength; see module doc); per point: whether the point itself fits
    its segment's structure).

    A segment can grow beyond its plane where the TSDF rounds a corner smoothly (at 3 cm the floor's
    segment of a tune room reached 0.39 m up chair legs and wall bottoms at its 95th height percentile),
    so the prior is meant only for the points that fit: a floor's or ceiling's points within
    ``level_band_m`` of its height, a wall's points facing sideways within ``horizontal_tol_deg`` on
    their own. (A floor's own points may tilt where the TSDF rounds its corner with a wall: they
    are floor, and keep the prior.)"""
    n_seg = len(counts)
    up = np.asarray(config.up, np.float64)
    up /= np.linalg.norm(up)
    ns = np.zeros((n_seg, 3))
    np.add.at(ns, seg, nrm.astype(np.float64))
    ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-9)
    # The TSDF normal points out of the surface towards the free space the camera saw it from, so
    # a floor's normal points up, a ceiling's down.
    nz = ns @ up
    h = pts.astype(np.float64) @ up
    order = np.argsort(seg, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(counts)])
    hs = h[order]
    lo = np.array([np.percentile(hs[bounds[s]:bounds[s + 1]], 5) for s in range(n_seg)])
    hi = np.array([np.percentile(hs[bounds[s]:bounds[s + 1]], 95) for s in range(n_seg)])
    med = np.array([np.median(hs[bounds[s]:bounds[s + 1]]) for s in range(n_seg)])
    area = counts * voxel * voxel          # about one zero-crossing point per voxel face of a surface
    cos_h = math.cos(math.radians(config.horizontal_tol_deg))
    sin_v = math.sin(math.radians(config.horizontal_tol_deg))
    prior = np.zeros((n_seg, NUM_CLASSES))
    fits = np.zeros(len(pts), bool)
    pz = nrm.astype(np.float64) @ up                       # each point's own normal
    up_face = (nz >= cos_h) & (area >= config.floor_min_area)
    down_face = (nz <= -cos_h) & (area >= config.floor_min_area)
    if up_face.any():
        h_floor = med[up_face].min()
        floor = (nz >= cos_h) & (np.abs(med - h_floor) <= config.level_band_m)
        prior[floor, L_FLOOR] = config.prior_floor
        found["floor"] = int(floor.sum())
        fits |= floor[seg] & (np.abs(h - h_floor) <= config.level_band_m)
    if down_face.any():
        h_ceil = med[down_face].max()
        ceil = (nz <= -cos_h) & (np.abs(med - h_ceil) <= config.level_band_m)
        prior[ceil, L_CEILING] = config.prior_ceiling
        found["ceiling"] = int(ceil.sum())
        fits |= ceil[seg] & (np.abs(h - h_ceil) <= config.level_band_m)
    wall = (np.abs(nz) <= sin_v) & (area >= config.wall_min_area) & ((hi - lo) >= config.wall_min_height)
    prior[wall, L_WALL] = config.prior_wall
    found["wall"] = int(wall.sum())
    fits |= wall[seg] & (np.abs(pz) <= sin_v)
    return prior, fits
