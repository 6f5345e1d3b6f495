"""Camera geometry the map needs: the inverse of a rigid pose and the (cached) rays of a pixel grid.

Owns nothing but small per-camera caches: the class update (measurement) and the ray cast both need
the rays of an image for the same few intrinsics, and rebuilding them per frame costs more than the
lookup. A map keeps one RayCache; it is not shared between maps (maps are not thread-safe).
"""
from __future__ import annotations

import numpy as np


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """T^-1 of a 4 x 4 rigid transform (R^T, -R^T t)."""
    Ti = np.eye(4)
    R = T[:3, :3]
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


class RayCache:
    """Pixel rays per camera model (intrinsics, image size, subsampling), a few models at most."""

    def __init__(self) -> None:
        self._cache: dict = {}

    def rays(self, K: np.ndarray, h: int, w: int, r: int) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame rays (z = 1) and their lengths of the subsampled pixel grid, cached."""
        key = (h, w, r, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        hit = self._cache.get(key)
        if hit is None:
            v, u = np.mgrid[0:h:r, 0:w:r].astype(np.float32)
            rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            hit = (rays.astype(np.float32), np.linalg.norm(rays, axis=-1).astype(np.float32))
            self._put(key, hit)
        return hit

    def pixel_coords(self, K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image coordinates (u - cx) / fx per column (1 x W) and (v - cy) / fy per row
        (H x 1), float32, cached: broadcast, they stand for the H x W grids at a fraction of the
        memory traffic."""
        key = ("px", width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        hit = self._cache.get(key)
        if hit is None:
            hit = (((np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :],
                   ((np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None])
            self._put(key, hit)
        return hit

    def _put(self, key: tuple, value: object) -> None:
        if len(self._cache) >= 8:      # a few camera models at most; drop all when it changes often
            self._cache.clear()
        self._cache[key] = value
