"""The typed block export: the state of some map blocks as plain arrays.

One type for everything that moves blocks between maps: SemanticMap.export_blocks() makes it, the
mapper node turns it into a MapBlockUpdate (clseg_nodes.conversions.map) and its point cloud, a
replica (the pseudo-label node's map) applies it with SemanticMap.apply_blocks(), and save() writes
it to an .npz. Owns the layout of those arrays; numpy only, so that the message code needs
nothing else to speak it.

As a Mapping it is its plain-array form, the .npz entries: ``np.savez(f, **export)`` writes it and
``BlockExport.from_arrays`` reads it back (scalars are 0-d arrays there).
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np

_ARRAYS = ("block_keys", "tsdf", "weight", "color", "label_voxels", "label_logp")
_SCALARS = {"version": np.int64, "voxel_size": np.float64, "block_resolution": np.int64, "num_classes": np.int64}


@dataclass(frozen=True, eq=False)
class BlockExport(Mapping):
    """N blocks of a map (R = block_resolution) and their M labelled voxels.

    block_keys N x 3 int32; tsdf, weight N x R x R x R float32 ([n, z, y, x]); color N x R x R x R x 3
    (0..255) or None (a map without colour); label_voxels M int64 = n * R^3 + z * R^2 + y * R + x
    (n = row in block_keys); label_logp M x num_classes float32 normalised log-probabilities;
    version: the map version the blocks are of.
    """

    block_keys: np.ndarray
    tsdf: np.ndarray
    weight: np.ndarray
    label_voxels: np.ndarray
    label_logp: np.ndarray
    version: int
    voxel_size: float
    block_resolution: int
    num_classes: int
    color: np.ndarray | None = None

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> "BlockExport":
        """The export of its plain-array form (e.g. an .npz written from one; extra entries are ignored)."""
        return cls(**{k: np.asarray(arrays[k]) for k in _ARRAYS if k in arrays},
                   version=int(arrays["version"]), voxel_size=float(arrays["voxel_size"]),
                   block_resolution=int(arrays["block_resolution"]), num_classes=int(arrays["num_classes"]))

    def __getitem__(self, name: str) -> np.ndarray:
        if name in _SCALARS:
            return np.array(getattr(self, name), _SCALARS[name])
        if name not in _ARRAYS or getattr(self, name) is None:
            raise KeyError(name)
        return getattr(self, name)

    def __iter__(self) -> Iterator[str]:
        return iter([k for k in _ARRAYS if getattr(self, k) is not None] + list(_SCALARS))

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def labelled_voxel_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(positions M x 3 float64, argmax labels M uint8) of the labelled voxels: the mapper's
        point cloud. A position is (voxel index + 0.5) * voxel_size, half a voxel off the grid point
        where the map samples that voxel (see grid), as the mapper has always published it."""
        r = int(self.block_resolution)
        lv = self.label_voxels
        n, rest = lv // r**3, lv % r**3
        zyx = np.stack([rest // (r * r), (rest // r) % r, rest % r], axis=1)
        xyz = (self.block_keys[n] * r + zyx[:, ::-1] + 0.5) * float(self.voxel_size)
        labels = self.label_logp.argmax(axis=1).astype(np.uint8)
        return xyz, labels
