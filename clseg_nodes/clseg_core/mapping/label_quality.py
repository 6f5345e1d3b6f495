"""Label-free quality figures of pseudo labels: what can be measured on a recording without ground
truth (a user's own robot data)."""
from __future__ import annotations

import numpy as np

DEPTH_INLIER_M = 0.05  # ray-cast and measured depth agree within this [m]


def depth_agreement(cast: np.ndarray, measured: np.ndarray, tol: float = DEPTH_INLIER_M) -> tuple[float, float]:
    """(median |cast - measured| [m], share within `tol`) over pixels where both are valid (> 0,
    finite); NaN, NaN when there are none. How well the map explains the frame's own depth: a pose
    or a map that drifted shows up here first."""
    both = (cast > 0) & np.isfinite(measured) & (measured > 0)
    if not both.any():
        return float("nan"), float("nan")
    err = np.abs(cast[both] - measured[both])
    return float(np.median(err)), float((err <= tol).mean())


def agreement(network: np.ndarray, pseudo: np.ndarray) -> tuple[int, int]:
    """(pixels where the network's label equals the pseudo label, labelled pseudo-label pixels)."""
    labelled = pseudo > 0
    return int((network[labelled] == pseudo[labelled]).sum()), int(labelled.sum())
