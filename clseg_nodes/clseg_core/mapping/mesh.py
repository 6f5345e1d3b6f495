"""The map's labelled triangle mesh as plain arrays, and its decimation to a triangle budget.

`SemanticMap.labelled_mesh()` makes a `LabelledMesh` (Open3D's marching cubes on the TSDF, each vertex
labelled by the ray-cast lookup rule); `export_mesh` writes it as PLY (~/save_map) and the mapper
node turns it into a `visualization_msgs/Marker` (clseg_nodes.conversions.map). numpy only.

Decimation (`decimate`) is vertex clustering on a cubic grid: the vertices of one cell become one
vertex at their mean, labelled with the most frequent label among them (a labelled one before
unlabelled), so no label is looked up again off the surface; triangles whose corners fall into fewer
than three cells disappear, as do repeats. The cell grows until the mesh fits the budget.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clseg_core.common.nyu40 import NUM_CLASSES, PALETTE


@dataclass(frozen=True, eq=False)
class LabelledMesh:
    """vertices V x 3 float32 (map frame, m); triangles T x 3 int32 (vertex rows, Open3D's winding);
    normals V x 3 float32 (unit, zero where unknown); labels V uint8 (argmax NYU40 class, 0 = no label);
    source_triangles: the triangle count before decimation (= len(triangles) when none). Open3D's
    marching cubes runs in parallel: the order of vertices and triangles differs from call to call."""

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    source_triangles: int

    @property
    def colors(self) -> np.ndarray:
        """V x 3 uint8: each vertex's label in the NYU40 palette (black = no label)."""
        return PALETTE[self.labels]

    @property
    def decimated(self) -> bool:
        return len(self.triangles) < self.source_triangles

    def __len__(self) -> int:
        return len(self.triangles)


def cluster(mesh: LabelledMesh, cell: float) -> LabelledMesh:
    """The mesh with its vertices merged per `cell`-sized cube (see the module doc)."""
    if len(mesh.vertices) == 0:
        return mesh
    q = np.floor(mesh.vertices / np.float32(cell)).astype(np.int64)
    q -= q.min(axis=0)
    ext = q.max(axis=0) + 1
    _, inv = np.unique((q[:, 0] * ext[1] + q[:, 1]) * ext[2] + q[:, 2], return_inverse=True)
    n = int(inv.max()) + 1
    count = np.bincount(inv, minlength=n).astype(np.float64)
    vertices = np.stack([np.bincount(inv, mesh.vertices[:, k], n) / count for k in range(3)], 1).astype(np.float32)
    normals = np.stack([np.bincount(inv, mesh.normals[:, k], n) for k in range(3)], 1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0).astype(np.float32)
    votes = np.bincount(inv * NUM_CLASSES + mesh.labels, minlength=n * NUM_CLASSES).reshape(n, NUM_CLASSES)
    votes[:, 0] = np.where(votes[:, 1:].any(axis=1), 0, votes[:, 0])   # a labelled vertex wins over none
    labels = votes.argmax(axis=1).astype(np.uint8)
    tri = inv[mesh.triangles].astype(np.int32)
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    _, first = np.unique(np.sort(tri, axis=1), axis=0, return_index=True)
    return _compact(vertices, tri[np.sort(first)], normals, labels, mesh.source_triangles)


def decimate(mesh: LabelledMesh, max_triangles: int, voxel_size: float) -> LabelledMesh:
    """The mesh with at most `max_triangles` triangles (0 = no limit): `cluster` with a cell of
    voxel_size * sqrt(triangles / max_triangles) (marching cubes makes a number of triangles that
    goes with the surface area in voxels), grown while the result is over the budget. If a few
    rounds do not get there (a degenerate mesh), the first max_triangles triangles are kept."""
    if max_triangles <= 0 or len(mesh) <= max_triangles:
        return mesh
    cell = voxel_size * float(np.sqrt(len(mesh) / max_triangles))
    out = mesh
    for _ in range(6):
        out = cluster(mesh, cell)
        if len(out) <= max_triangles:
            return out
        cell *= max(1.1, float(np.sqrt(len(out) / max_triangles)) * 1.05)
    return _compact(out.vertices, out.triangles[:max_triangles], out.normals, out.labels, mesh.source_triangles)


def _compact(vertices: np.ndarray, triangles: np.ndarray, normals: np.ndarray, labels: np.ndarray,
             source_triangles: int) -> LabelledMesh:
    """The mesh of these triangles with the vertices no triangle uses left out (rows renumbered)."""
    used = np.zeros(len(vertices), bool)
    used[triangles.reshape(-1)] = True
    row = np.cumsum(used, dtype=np.int64) - 1
    return LabelledMesh(vertices[used], row[triangles].astype(np.int32), normals[used], labels[used],
                        source_triangles)
