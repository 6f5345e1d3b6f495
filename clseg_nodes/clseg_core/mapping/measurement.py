"""How a labelled frame updates the class table: pixel -> voxel association and measurement models.

The algorithm that writes class evidence into the storage (`grid` slots, `classes` rows); nothing
else does.

Measurement models (per observation, in log space; a constant shared by all classes cancels in the
normalisation, so each observation is a scatter-add on 1 or k entries):

* ``kimera``: one-hot label with probability ``p_meas`` (0.8), the rest spread uniformly over the 39
  other classes -- Kimera-Semantics' likelihood matrix;
* ``confidence``: the network's top-k softmax probabilities tempered by ``confidence_weight`` w,
  ``log p = w * log(prob)``; classes outside the top-k share the remaining mass uniformly. With
  k = 1, w = 1 and prob = p_meas it is exactly the kimera update.

Pixels labelled 0 (or >= NUM_CLASSES, e.g. 255 = ignore) bring no class evidence.

Voxel association: a back-projected pixel (every r_sub-th, eq. 4.4) at map point p with unit ray
direction d updates the voxels nearest to ``p + j * voxel_size * d``, j in ``-label_band..label_band``.
"""
from __future__ import annotations

import math

import numpy as np
import torch  # only for index_add_ (a scatter-add numpy lacks at speed)

from clseg_core.mapping.camera import RayCache
from clseg_core.mapping.classes import NUM_REAL, ClassTable
from clseg_core.mapping.grid import BlockGrid
from clseg_core.common.nyu40 import NUM_CLASSES

# Z_obj of thesis eq. 4.4 (r_sub = d_voxel * f_x / Z_obj): the farthest depth at which
# neighbouring sampled pixels must still land at most one voxel apart. The thesis quotes 5 m and
# "5 at 5 cm"; that needs ~5.8 m at f_x = 577 (0.05 * 577 / 5 = 5.77), so we use 6 m:
# round(0.05 * 585 / 6) = round(4.875) = 5 for the Kinect at 640x480, 2 at 320x240 (f_x = 292.5).
Z_OBJ_M = 6.0

MEASUREMENT_MODELS = ("kimera", "confidence")
_PROB_EPS = 1e-6


class MeasurementModel:
    """One of MEASUREMENT_MODELS with its parameters (p_meas: kimera; confidence_weight: confidence)."""

    def __init__(self, kind: str, p_meas: float, confidence_weight: float) -> None:
        if kind not in MEASUREMENT_MODELS:
            raise ValueError(f"measurement_model must be one of {MEASUREMENT_MODELS}, got {kind!r}")
        if not 1.0 / NUM_REAL < p_meas < 1.0:
            raise ValueError(f"p_meas must be in (1/{NUM_REAL}, 1), got {p_meas}")
        self.kind = kind
        self.p_meas = float(p_meas)
        self.confidence_weight = float(confidence_weight)
        # Log-likelihood ratio of the observed class over any other one: what one kimera vote adds.
        self.kimera_delta = math.log(self.p_meas) - math.log((1.0 - self.p_meas) / (NUM_REAL - 1))

    def update(self, logp: np.ndarray, rows: np.ndarray, obs: np.ndarray, lab: np.ndarray, valid: np.ndarray,
               ids: np.ndarray | None, probs: np.ndarray | None) -> None:
        """Add the evidence of observations to class-table rows in place: update i is observation
        (sampled pixel) obs[i] into row rows[i]; lab / ids / probs are the sampled pixel grids, valid
        which of their pixels are the observations."""
        flat = torch.from_numpy(logp).view(-1)            # shares memory with the table
        C = NUM_CLASSES
        if self.kind == "kimera":
            cls = lab[valid].astype(np.int64)[obs]
            idx = torch.from_numpy(rows * C + cls)
            flat.index_add_(0, idx, torch.full((idx.numel(),), self.kimera_delta, dtype=torch.float32))
        else:
            assert ids is not None and probs is not None    # the confidence model has top-k (check_frame)
            k = ids.shape[0]
            pid = ids[:, valid].astype(np.int64)                    # k x N
            pp = np.clip(probs[:, valid], _PROB_EPS, 1.0)
            rest = np.clip(1.0 - pp.sum(0), _PROB_EPS, 1.0)
            q_rest = rest / max(1, NUM_REAL - k)                    # mass of each class outside the top-k
            delta = (self.confidence_weight * (np.log(pp) - np.log(q_rest)[None, :])).astype(np.float32)
            bad = (pid <= 0) | (pid >= NUM_CLASSES)                 # "unlabeled" / ignore: no evidence
            delta[bad] = 0.0
            pid[bad] = 0
            for j in range(k):
                flat.index_add_(0, torch.from_numpy(rows * C + pid[j][obs]), torch.from_numpy(delta[j][obs]))


def update_classes(grid: BlockGrid, classes: ClassTable, model: MeasurementModel, rays: RayCache,
                   depth: np.ndarray, K: np.ndarray, T: np.ndarray, r: int, labels: np.ndarray | None,
                   top_k_ids: np.ndarray | None, top_k_probs: np.ndarray | None, th_net: float,
                   label_band: int, voxel_size: float) -> tuple[int, int, int]:
    """Fuse a frame's classes (see SemanticMap.integrate) into the voxels of its already integrated
    geometry. Returns (pixels that carried a class, (pixel, voxel) updates applied, new table rows)."""
    h, w = depth.shape
    ray_dirs, ray_len = rays.rays(K, h, w, r)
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
    if labels is not None:
        lab = np.asarray(labels)[::r, ::r]
    else:
        assert ids is not None                                  # the caller passes labels or top-k ids
        lab = ids[0]
    valid &= (lab > 0) & (lab < NUM_CLASSES)                   # 0 = unlabeled, >= 41 e.g. 255 = ignore
    if th_net > 0:
        assert probs is not None                                # th_net > 0 needs top-k (check_frame)
        valid &= probs[0] >= th_net
    n = int(valid.sum())
    if n == 0:
        return n, 0, 0
    R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    ray_c = ray_dirs[valid]                                     # N x 3, z = 1
    p = (ray_c * z[valid][:, None]) @ R.T + t                   # map points
    d = (ray_c / ray_len[valid][:, None]) @ R.T                 # unit ray directions
    band = np.arange(-label_band, label_band + 1, dtype=np.float32) * np.float32(voxel_size)
    q = p[None, :, :] + band[:, None, None] * d[None, :, :]    # B x N x 3
    g = np.rint(q.reshape(-1, 3) * np.float32(1.0 / voxel_size)).astype(np.int32).T
    lin, found = grid.grid_lin(g[0], g[1], g[2])
    lin = lin[found]
    obs = np.tile(np.arange(n), len(band))[found]              # observation (pixel) of each update
    if lin.size == 0:
        return n, 0, 0
    rows, n_new = classes.rows_for(grid.slot_flat(), lin)
    model.update(classes.logp, rows, obs, lab, valid, ids, probs)
    classes.mark_changed(rows)
    return n, int(lin.size), n_new
