"""The pseudo label of one view: the map's ray-cast top-k from the view's pose, refined in 2D with the
view's colour image when asked (`refine_2d`). One function for everything that makes such a label —
the pseudo-label node, `./clseg bench pseudo_labels`, `./clseg bench adapt`, the tests — so that they
cannot drift apart. No ROS imports.
"""
from __future__ import annotations

import numpy as np

from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.mapping import refine_2d
from clseg_core.mapping.raycast import RaycastResult
from clseg_core.mapping.semantic_map import SemanticMap


def view_label(smap: SemanticMap, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
               table: tuple[np.ndarray, np.ndarray] | None = None, color: np.ndarray | None = None,
               refine_2d_spec: str = "", memory: dict | None = None, depth: np.ndarray | None = None,
               cast: bool = True, refine_2d_cfg: refine_2d.Refine2dConfig = refine_2d.Refine2dConfig(),
               ) -> tuple[RaycastResult, np.ndarray, np.ndarray]:
    """(ray cast, top-k ids k x H x W uint8, probabilities k x H x W float32) of the view.

    table: a hindsight refinement's class table (`segments.refine(...).table`) or None for the map's
    own. The 2D refinement runs when `refine_2d_spec` is set and `color` is given with the label's
    size (otherwise the ray cast is returned as it is); `memory` is `refine_2d.apply`'s memory of the
    frame before (flow's partner): pass the same dict for consecutive views of a sequence. depth: the
    view's own measured depth (metres), to look the labels up at its points (`SemanticMap.raycast`);
    cast False: at those points only, without the ray cast. refine_2d_cfg: the 2D refinements' parameters
    (`./clseg bench pseudo_labels --sweep-2d` varies them)."""
    res = smap.raycast(K, T_map_camera, width, height, table=table, measured_depth=depth, cast=cast)
    ids, probs = res.top_k_ids, res.top_k_probs
    if refine_2d_spec and color is not None and color.shape[:2] == ids.shape[1:]:
        ids, probs = refine_2d.apply(refine_2d_spec, color, ids, probs, NUM_CLASSES, {} if memory is None else memory,
                                     cfg=refine_2d_cfg)
    return res, ids, probs
