"""Hindsight refinement of the semantic map: geometric segments, their pooled evidence, the refined table.

The network's errors repeat from every view (a striped wall is "sofa" from every side), so voting
over views cannot fix them; the map knows what the network does not: which surface points belong to
one surface, what is flat, vertical, at floor or ceiling height. This module turns that into a
second class table for the ray cast (:meth:`SemanticMap.raycast` ``table=``):

1. Surface: Open3D's zero-crossing points of the TSDF (``extract_point_cloud``) with their TSDF
   normals; each point is tied to the class-table row the ray cast would read there.
2. Segments: region growing as connected components of the graph whose edges join surface points
   closer than ``1.5 voxels`` with normals within ``segment_angle_deg`` and each within ``plane_tol``
   voxels of the other's tangent plane, so that a surface does not leak round the TSDF's smoothed
   corners (the smooth-surface
   criterion of ScanNet's Segmentator / Felzenszwalb-Huttenlocher with a fixed threshold instead of
   an adaptive one). Components are found by min-label propagation with pointer jumping (torch
   scatter-min), all vectorised.
3. Evidence: each voxel's class evidence as *shares* (:func:`voxel_shares`): with the kimera model
   the fraction of the views that voted for each class (recovered exactly from its log-probabilities),
   with the confidence model the log-probabilities tempered to a range of ``temper`` nats. Kimera's
   posterior saturates (hundreds of nats after a few dozen views), which would make any pooling or
   prior powerless; shares say "60 % of the views said sofa". Smoothed by ``smoothing``. A segment's
   distribution is the area-weighted mean of its points' shares.
4. Structural prior (``prior_strength`` nats, 6 by default; 0 = off; `priors`): per segment the
   structural class (floor, ceiling, wall) it supports from gravity, each weighted by its share
   ``prior_floor`` / ``prior_ceiling`` / ``prior_wall`` (1 / 1 / 0 by default: the wall term pulls
   windows, doors and pictures coplanar with a wall to `wall`). It is added to the segment's
   log-distribution of its split rows (5.), never a hard overwrite.
5. Rows whose views agree -- own best share at least ``keep_share`` of at least ``keep_min_votes``
   votes (kimera; the confidence model has no vote count) -- keep their class: the refinement
   decides only where the evidence is split (a consistently seen floor mat on the floor, a curtain
   before a wall stay what the views say). The other rows of a segment of at least
   ``min_segment_points`` points are fused with their segment,
   ``log p = (1 - w) log own + w log segment + prior_strength * share * [structural class of the segment]``
   with ``w = segment_weight``. Rows off the surface or in small segments keep their own shares.
   The top-3 of the result is the refined table; the segment confidence (the segment's share of the
   row's label) is reported beside it.

Owns the refinement's configuration (RefineConfig, the prior's fields included) and result; reads
the map (grid surface, class table, lookup rule) and writes nothing to it. The gravity prior is
`priors`: what the map's geometry says about a segment's class, apart from how segments are found
and fused.

No ROS imports. Cost: one pass over the surface points per hindsight pass (see bench_pseudo_labels).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import open3d.core as o3c
import torch

from clseg_core.mapping.classes import TOP_K
from clseg_core.mapping.priors import structural_prior
from clseg_core.mapping.raycast import lookup_rows
from clseg_core.common.nyu40 import NUM_CLASSES


@dataclass(frozen=True)
class RefineConfig:
    """Parameters of the hindsight refinement (see the module docstring)."""

    segments: bool = True
    segment_angle_deg: float = 15.0
    plane_tol: float = 0.25
    segment_weight: float = 0.3
    min_segment_points: int = 30
    temper: float = 4.0
    smoothing: float = 0.02
    keep_share: float = 0.9
    keep_min_votes: float = 10.0
    prior_strength: float = 6.0       # nats; on the tune rooms 6 and 12 are alike (README)
    prior_floor: float = 1.0          # per structural class, the share of prior_strength it gets:
    prior_ceiling: float = 1.0        # floor and ceiling on, the wall off by default (on the tune rooms the
    prior_wall: float = 0.0           # wall term cost 1.2-2.4 points: windows, doors, pictures go to wall)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    horizontal_tol_deg: float = 15.0
    floor_min_area: float = 0.5
    level_band_m: float = 0.12
    wall_min_area: float = 1.0
    wall_min_height: float = 1.2

    def __post_init__(self) -> None:
        if not 0.0 <= self.segment_weight <= 1.0:
            raise ValueError(f"segment_weight must be in [0, 1], got {self.segment_weight}")
        if not 0.0 < self.keep_share <= 1.0:
            raise ValueError(f"keep_share must be in (0, 1], got {self.keep_share}")
        if not 0.0 < self.smoothing < 1.0:
            raise ValueError(f"smoothing must be in (0, 1), got {self.smoothing}")
        if self.temper <= 0:
            raise ValueError(f"temper must be > 0, got {self.temper}")
        if self.prior_strength < 0:
            raise ValueError(f"prior_strength must be >= 0, got {self.prior_strength}")
        for name in ("prior_floor", "prior_ceiling", "prior_wall"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if np.linalg.norm(self.up) < 1e-6:
            raise ValueError("up must be a non-zero vector")


@dataclass
class Refinement:
    """A refined class table for :meth:`SemanticMap.raycast` (``table=(top_ids, top_probs)``) and
    what it found. segment_of_row: segment id per class-table row (-1: not on the extracted surface
    or in a segment too small to pool); segment_conf: per table column (rows, then the sentinel), the
    segment's pooled probability of the row's refined label (0 where none); index it with
    RaycastResult.columns."""

    top_ids: np.ndarray
    top_probs: np.ndarray
    segment_of_row: np.ndarray
    segment_conf: np.ndarray
    segments: int = 0
    structural: dict[str, int] = field(default_factory=dict)   # segments that got each prior
    points: int = 0
    ms: float = 0.0

    @property
    def table(self) -> tuple[np.ndarray, np.ndarray]:
        return self.top_ids, self.top_probs


def connected_components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Component label (int64, the smallest member index) of each of n nodes of the undirected graph
    with edges (i[k], j[k]): min-label propagation along edges plus pointer jumping until stable."""
    lab = torch.arange(n, dtype=torch.int64)
    if len(i) == 0:
        return lab.numpy()
    ti, tj = torch.from_numpy(np.asarray(i, np.int64)), torch.from_numpy(np.asarray(j, np.int64))
    while True:
        m = torch.minimum(lab[ti], lab[tj])
        new = lab.clone()
        new.scatter_reduce_(0, ti, m, reduce="amin")
        new.scatter_reduce_(0, tj, m, reduce="amin")
        while True:                                    # pointer jumping: follow labels to their root
            jumped = new[new]
            if torch.equal(jumped, new):
                break
            new = jumped
        if torch.equal(new, lab):
            return lab.numpy()
        lab = new


def voxel_shares(smap, rows: int, temper: float) -> tuple[np.ndarray, np.ndarray]:
    """Per class-table row, the share of its class evidence per class (rows x C, rows sum to 1),
    and the number of votes behind it (kimera; +inf for the confidence model, which cannot tell).

    kimera: every observation adds the same delta to one class, so (logp - row minimum) / delta
    are the vote counts (some class always has none); their shares are a calibrated "what fraction
    of the views said c", which Kimera's posterior (saturated after a few dozen views) is not.
    confidence: the log-probabilities tempered to a range of `temper` nats and normalised."""
    lp = smap.classes.logp[:rows].astype(np.float64)
    fin = np.isfinite(lp)
    mn = np.where(fin, lp, np.inf).min(1, keepdims=True)
    mx = np.where(fin, lp, -np.inf).max(1, keepdims=True)
    if smap.measurement_model == "kimera":
        counts = np.where(fin, (lp - mn) / smap.model.kimera_delta, 0.0)
        tot = counts.sum(1, keepdims=True)
        uniform = np.where(fin, 1.0, 0.0) / fin.sum(1, keepdims=True)
        return np.where(tot > 1e-9, counts / np.maximum(tot, 1e-12), uniform), tot[:, 0]
    scale = np.minimum(1.0, temper / np.maximum(mx - mn, 1e-9))
    e = np.where(fin, np.exp((lp - mx) * scale), 0.0)
    return e / e.sum(1, keepdims=True), np.full(rows, np.inf)


def refine(smap, config: RefineConfig = RefineConfig()) -> Refinement | None:
    """The refined class table of `smap` (a SemanticMap), or None when it has no labelled surface."""
    t0 = time.perf_counter()
    n_rows = smap.labeled_voxel_count
    if n_rows == 0 or smap.block_count == 0:
        return None
    pcd = smap.grid.vbg.extract_point_cloud(smap.weight_threshold)
    if "positions" not in pcd.point or "normals" not in pcd.point or pcd.point.positions.shape[0] == 0:
        return None
    pts = pcd.point.positions.numpy().astype(np.float32)
    nrm = pcd.point.normals.numpy().astype(np.float32)
    # Open3D extracts the surface points in parallel, in an order that changes from call to call;
    # the graph, the segment sums and the row -> segment assignment below depend on that order, so
    # put the points in a canonical order first (by position, then normal).
    order = np.lexsort((nrm[:, 2], nrm[:, 1], nrm[:, 0], pts[:, 2], pts[:, 1], pts[:, 0]))
    pts, nrm = pts[order], nrm[order]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
    v = pts * np.float32(1.0 / smap.voxel_size)
    rows = lookup_rows(smap.grid, v[:, 0], v[:, 1], v[:, 2])
    keep = rows >= 0
    pts, nrm, v, rows = pts[keep], nrm[keep], v[keep], rows[keep].astype(np.int64)
    n = len(pts)
    if n == 0:
        return None
    C = NUM_CLASSES
    eps = config.smoothing
    raw, votes = voxel_shares(smap, n_rows, config.temper)
    shares = (1.0 - eps) * raw + eps / (C - 1)
    shares[:, 0] = 0.0
    log_own = np.log(np.maximum(shares, 1e-300))
    log_own[:, 0] = -np.inf
    fused = log_own.copy()
    seg_of_row = np.full(n_rows, -1, np.int64)
    seg_conf = np.zeros(smap.classes.top_ids.shape[1], np.float32)     # laid out like the table (+ sentinel)
    structural = {"floor": 0, "ceiling": 0, "wall": 0}
    n_seg = 0
    if config.segments and n > 1:
        # -- graph and components
        nns = o3c.nns.NearestNeighborSearch(o3c.Tensor.from_numpy(pts))
        radius = 1.5 * smap.voxel_size
        nns.hybrid_index(radius)
        idx_t, _, _ = nns.hybrid_search(o3c.Tensor.from_numpy(pts), radius, 12)
        idx: np.ndarray = idx_t.numpy().astype(np.int64)
        src = np.repeat(np.arange(n, dtype=np.int64), idx.shape[1])
        dst = idx.reshape(-1)
        ok = (dst >= 0) & (dst != src)
        src, dst = src[ok], dst[ok]
        cos = np.einsum("ij,ij->i", nrm[src], nrm[dst])
        off = np.abs(np.einsum("ij,ij->i", pts[dst] - pts[src], nrm[src]))    # distance from the tangent plane
        ok = (cos >= math.cos(math.radians(config.segment_angle_deg))) & (off <= config.plane_tol * smap.voxel_size)
        comp = connected_components(n, src[ok], dst[ok])
        uniq, seg, counts = np.unique(comp, return_inverse=True, return_counts=True)
        n_seg = len(uniq)
        # -- segment evidence: area-weighted mean of the members' shares
        S = np.zeros((n_seg, C), np.float64)
        np.add.at(S, seg, shares[rows])
        S /= np.maximum(S.sum(1, keepdims=True), 1e-12)
        log_S = np.log(np.maximum(S, 1e-300))
        log_S[:, 0] = -np.inf
        # -- structural prior
        prior_term = np.zeros_like(log_S)
        fits = np.zeros(n, bool)
        if config.prior_strength > 0:
            prior, fits = structural_prior(pts, nrm, seg, counts, smap.voxel_size, config, structural)
            prior_term = config.prior_strength * prior
        big = counts >= config.min_segment_points
        # the rows a ray cast reads on this surface: the nearest labelled voxel of each surface point
        # and of the points one voxel off along its normal (the label band on both sides)
        fit_of_row = np.zeros(n_rows, bool)   # the prior applies to a row whose point fits the structure
        for k in (-1.0, 1.0):
            q = v + np.float32(k) * nrm
            rk = lookup_rows(smap.grid, q[:, 0], q[:, 1], q[:, 2]).astype(np.int64)
            hit = rk >= 0
            seg_of_row[rk[hit]] = seg[hit]
            fit_of_row[rk[hit]] = fits[hit]
        seg_of_row[rows] = seg          # a row reached by several points takes the last one's segment
        fit_of_row[rows] = fits
        on = seg_of_row >= 0
        on &= big[np.maximum(seg_of_row, 0)]
        seg_of_row[~on] = -1
        r_seg = np.flatnonzero(on)            # rows on a segment large enough to pool (segment_conf)
        # rows whose views agree (own best share >= keep_share) keep their class: the refinement
        # only decides where the evidence is split
        on &= (shares.max(1) < config.keep_share) | (votes < config.keep_min_votes)
        r_on = np.flatnonzero(on)
        s_on = seg_of_row[r_on]
        w = config.segment_weight
        with np.errstate(invalid="ignore"):       # 0 * -inf in the class-0 column, overwritten below
            fused[r_on] = (1.0 - w) * log_own[r_on] + w * log_S[s_on] + prior_term[s_on] * fit_of_row[r_on, None]
    # -- top-3 of the fused table (class 0 never wins)
    fused[:, 0] = -np.inf
    m = fused.max(1, keepdims=True)
    prob = np.exp(fused - m)
    prob /= prob.sum(1, keepdims=True)
    order = np.argsort(-prob, axis=1, kind="stable")[:, :TOP_K]   # ties (zeros) in class order on every CPU
    top_ids = np.zeros((TOP_K, smap.classes.top_ids.shape[1]), np.uint8)
    top_probs = np.zeros((TOP_K, smap.classes.top_probs.shape[1]), np.float32)
    top_ids[:, :n_rows] = order.T.astype(np.uint8)
    top_probs[:, :n_rows] = np.take_along_axis(prob, order, 1).T.astype(np.float32)
    if n_seg:
        seg_conf[r_seg] = S[seg_of_row[r_seg], top_ids[0, r_seg]]
    return Refinement(top_ids=top_ids, top_probs=top_probs, segment_of_row=seg_of_row, segment_conf=seg_conf,
                      segments=n_seg, structural=structural, points=n, ms=(time.perf_counter() - t0) * 1e3)
