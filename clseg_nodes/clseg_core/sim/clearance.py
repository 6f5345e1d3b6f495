"""The free space the camera needs in a synthetic room: a 5 cm grid over the floor of the horizontal
distance to the nearest wall or object the camera must keep clear of (:func:`_clearance_grid`), and
the clearances that the room builder keeps walkable and the trajectory keeps to. No ROS imports.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import ndimage

from clseg_core.sim.room import L_FLOORMAT, RoomObject

_CLEAR_RES = 0.05      # clearance grid resolution, m
_CAM_Z = (1.2, 1.7)    # camera height range
_CLEARANCE = 0.5       # required distance camera <-> any surface
_PLAN_CLEAR = 0.66     # clearance of the planned path (slack for smoothing and hand shake)
_HARD_CLEAR = 0.56     # clearance the walker never goes below


def _clearance_grid(W: float, D: float, objects: Sequence[RoomObject]) -> np.ndarray:
    """Horizontal distance (m) from each cell centre of a 5 cm grid over the room to the nearest
    wall or object footprint that the camera (at 1.2..1.7 m) must keep clear of."""
    nx, ny = int(math.ceil(W / _CLEAR_RES)), int(math.ceil(D / _CLEAR_RES))
    occ = np.ones((ny + 2, nx + 2), dtype=np.uint8)   # 1 = free; border = wall
    occ[0, :] = occ[-1, :] = 0
    occ[:, 0] = occ[:, -1] = 0
    zlo, zhi = _CAM_Z[0] - _CLEARANCE, _CAM_Z[1] + _CLEARANCE
    for ob in objects:
        if ob.label == L_FLOORMAT:
            continue
        floor_standing = ob.lo[2] < 0.1
        if not floor_standing and not (ob.lo[2] < zhi and ob.hi[2] > zlo):
            continue
        i0 = int(math.floor(ob.lo[1] / _CLEAR_RES)) + 1
        i1 = int(math.ceil(ob.hi[1] / _CLEAR_RES)) + 1
        j0 = int(math.floor(ob.lo[0] / _CLEAR_RES)) + 1
        j1 = int(math.ceil(ob.hi[0] / _CLEAR_RES)) + 1
        occ[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)] = 0
    # scipy's exact transform, not cv2.distanceTransform(DIST_MASK_PRECISE): OpenCV's SIMD path gave
    # results 1-2 ulp apart from call to call (it depends on the buffer's alignment), and the walker's
    # path with them: two generations of the sample differed by up to 7e-8 m in their poses.
    dist = ndimage.distance_transform_edt(occ).astype(np.float32)
    # distance from a free cell centre to the nearest occupied cell centre, minus half a cell
    # (the occupied cell's edge) -> conservative distance to the obstacle boundary
    return np.maximum(dist * _CLEAR_RES - 0.5 * _CLEAR_RES, 0.0)[1:-1, 1:-1]
