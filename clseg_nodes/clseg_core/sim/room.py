"""Geometry of the synthetic rooms: the NYU40 ids the builder labels triangles with, box and
cylinder meshes, the parts of one object in its local frame (:class:`_Obj`), placed objects
(:class:`RoomObject`), materials (:class:`MaterialTable`, built by :class:`_Materials`) and the
furnished :class:`Room` (one triangle mesh with a NYU40 class and a material per triangle, and its
RaycastingScene). :func:`clseg_core.sim.room_builder.make_room` makes rooms. No ROS imports.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike

from clseg_core.common.nyu40 import class_id
from clseg_core.sim.styles import TEXTURE_KINDS, Finish

__all__ = ["MaterialTable", "RoomObject", "Room"]

L_WALL, L_FLOOR, L_CABINET, L_BED, L_CHAIR = (class_id(n) for n in ("wall", "floor", "cabinet", "bed", "chair"))
L_SOFA, L_TABLE, L_DOOR, L_WINDOW, L_BOOKSHELF = (class_id(n) for n in ("sofa", "table", "door", "window", "bookshelf"))
L_PICTURE, L_COUNTER, L_BLINDS, L_DESK, L_SHELVES = (class_id(n) for n in ("picture", "counter", "blinds", "desk", "shelves"))
L_CURTAIN, L_DRESSER, L_PILLOW, L_FLOORMAT = (class_id(n) for n in ("curtain", "dresser", "pillow", "floormat"))
L_CEILING, L_BOOKS, L_FRIDGE, L_TV = (class_id(n) for n in ("ceiling", "books", "refrigerator", "television"))
L_BOX, L_WHITEBOARD, L_NIGHTSTAND, L_SINK = (class_id(n) for n in ("box", "whiteboard", "nightstand", "sink"))
L_LAMP, L_OTHERPROP = class_id("lamp"), class_id("otherprop")

_BOX_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                   [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.float64)
_BOX_T = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                   [2, 3, 7], [2, 7, 6], [1, 2, 6], [1, 6, 5], [3, 0, 4], [3, 4, 7]], dtype=np.int64)


def _box_mesh(lo: ArrayLike, hi: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    lo_a = np.asarray(lo, dtype=np.float64)
    hi_a = np.asarray(hi, dtype=np.float64)
    return lo_a + _BOX_V * (hi_a - lo_a), _BOX_T


def _cyl_mesh(base: Sequence[float], radius: float, height: float, axis: int = 2,
              seg: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder from ``base`` (centre of the first cap) along +axis, outward winding."""
    th = np.linspace(0.0, 2.0 * np.pi, seg, endpoint=False)
    ring = np.stack([radius * np.cos(th), radius * np.sin(th)], axis=1)
    v = np.zeros((2 * seg + 2, 3))
    v[:seg, :2] = ring
    v[seg:2 * seg, :2] = ring
    v[seg:2 * seg, 2] = height
    v[2 * seg + 1, 2] = height
    k = np.arange(seg)
    k1 = (k + 1) % seg
    tris = np.concatenate([
        np.stack([k, k1, seg + k1], 1), np.stack([k, seg + k1, seg + k], 1),
        np.stack([np.full(seg, 2 * seg), k1, k], 1), np.stack([np.full(seg, 2 * seg + 1), seg + k, seg + k1], 1),
    ])
    if axis == 0:
        v = v[:, [2, 0, 1]]
    elif axis == 1:
        v = v[:, [1, 2, 0]]
    return v + np.asarray(base, dtype=np.float64), tris


def _rotz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Obj:
    """Parts of one object (or group) in a local frame: x along the wall, y into the room, z up."""

    def __init__(self, name: str, label: int) -> None:
        self.name = name
        self.label = label
        self.verts: list[np.ndarray] = []
        self.tris: list[np.ndarray] = []
        self.tri_label: list[np.ndarray] = []
        self.tri_mat: list[np.ndarray] = []
        self.reserve: list[tuple[np.ndarray, np.ndarray]] = []  # extra collision boxes (clearances)

    def _add(self, v: np.ndarray, t: np.ndarray, label: int, mat: int) -> None:
        self.verts.append(v)
        self.tris.append(t)
        self.tri_label.append(np.full(len(t), label, dtype=np.uint8))
        self.tri_mat.append(np.full(len(t), mat, dtype=np.int32))

    def box(self, lo: Sequence[float], hi: Sequence[float], label: int, mat: int) -> None:
        lo_a, hi_a = np.minimum(lo, hi), np.maximum(lo, hi)
        if np.any(hi_a - lo_a <= 1e-4):
            return
        self._add(*_box_mesh(lo_a, hi_a), label, mat)

    def cyl(self, base: Sequence[float], radius: float, height: float, label: int, mat: int,
            axis: int = 2, seg: int = 16) -> None:
        self._add(*_cyl_mesh(base, radius, height, axis, seg), label, mat)

    def reserve_box(self, lo: Sequence[float], hi: Sequence[float]) -> None:
        self.reserve.append((np.asarray(lo, float), np.asarray(hi, float)))

    def merge(self, other: "_Obj", yaw: float = 0.0, center: Sequence[float] | None = None) -> None:
        """Adds ``other`` rotated by yaw about its footprint centre, that centre moved to ``center``."""
        lo, hi = other.bounds()
        c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
        tgt = c if center is None else np.array([center[0], center[1], 0.0])
        R = _rotz(yaw)
        for v, t, lab, m in zip(other.verts, other.tris, other.tri_label, other.tri_mat):
            self.verts.append((v - c) @ R.T + tgt)
            self.tris.append(t)
            self.tri_label.append(lab)
            self.tri_mat.append(m)
        for rlo, rhi in other.reserve:
            corners = _BOX_V * (rhi - rlo) + rlo
            pts = (corners - c) @ R.T + tgt
            self.reserve.append((pts.min(0), pts.max(0)))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        allv = np.concatenate(self.verts) if self.verts else np.zeros((1, 3))
        lo, hi = allv.min(0), allv.max(0)
        for rlo, rhi in self.reserve:
            lo, hi = np.minimum(lo, rlo), np.maximum(hi, rhi)
        return lo, hi

    def mesh_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        allv = np.concatenate(self.verts)
        return allv.min(0), allv.max(0)


@dataclass
class RoomObject:
    """One placed object (or group, e.g. a desk with its chair) in map coordinates.

    lo, hi: axis-aligned bounds of its geometry; reserve_lo/hi include clearances (door swing).
    """

    name: str
    label: int
    lo: np.ndarray
    hi: np.ndarray
    reserve_lo: np.ndarray
    reserve_hi: np.ndarray
    verts: np.ndarray = field(repr=False)
    tris: np.ndarray = field(repr=False)
    tri_label: np.ndarray = field(repr=False)
    tri_mat: np.ndarray = field(repr=False)
    on_wall: bool = False
    central: bool = False


@dataclass
class MaterialTable:
    """Per-material parameters, indexed by the per-triangle material id (struct of arrays).

    base, color2: K x 3 float32 linear RGB reflectance (or radiance where emissive > 0).
    kind: K int8 index into :data:`TEXTURE_KINDS`; scale (m), contrast: K float32;
    emissive: K float32, > 0 for self-lit surfaces (window views, lamp shades, screens);
    offset: K x 2 float32 texture offset (m); rotate: K bool (swap the in-plane axes);
    gloss: K float32 specular strength (0 = matte).
    """

    base: np.ndarray
    color2: np.ndarray
    kind: np.ndarray
    scale: np.ndarray
    contrast: np.ndarray
    emissive: np.ndarray
    offset: np.ndarray
    rotate: np.ndarray
    gloss: np.ndarray

    def __len__(self) -> int:
        return int(len(self.kind))


# columns of Room.packed_materials()
_P_OFFU, _P_OFFV, _P_INVS, _P_CONTRAST, _P_EMIT, _P_KIND, _P_AXIS, _P_ROT, _P_GLOSS = range(6, 15)
_P_COLS = 16


def _srgb_to_lin(c: ArrayLike) -> np.ndarray:
    return np.clip(np.asarray(c, dtype=np.float64) / 255.0, 0.0, 1.0) ** 2.2


class _Materials:
    def __init__(self, rng: np.random.Generator, jitter: float) -> None:
        self.rng = rng
        self.jitter = jitter
        self.rows: list[tuple] = []

    def add(self, finish: Finish, emissive: float = 0.0, jitter: float | None = None) -> int:
        j = self.jitter if jitter is None else jitter
        rgb = np.asarray(finish.color, dtype=np.float64)
        gain = 1.0 + j * self.rng.normal()
        rgb = np.clip(rgb * gain * (1.0 + 0.5 * j * self.rng.normal(size=3)), 0, 255)
        base = _srgb_to_lin(rgb)
        tex = finish.texture
        col2 = base * 0.5 if tex.color2 is None else _srgb_to_lin(tex.color2) * (base.mean() + 1e-3) / (
            _srgb_to_lin(finish.color).mean() + 1e-3)
        col2 = np.clip(col2, 0.0, 1.0)
        off = self.rng.uniform(0.0, 50.0, size=2)
        self.rows.append((base, col2, TEXTURE_KINDS.index(tex.kind), tex.scale, tex.contrast, emissive,
                          off, tex.rotate, finish.gloss))
        return len(self.rows) - 1

    def table(self) -> MaterialTable:
        r = self.rows
        return MaterialTable(
            base=np.array([x[0] for x in r], dtype=np.float32),
            color2=np.array([x[1] for x in r], dtype=np.float32),
            kind=np.array([x[2] for x in r], dtype=np.int8),
            scale=np.array([x[3] for x in r], dtype=np.float32),
            contrast=np.array([x[4] for x in r], dtype=np.float32),
            emissive=np.array([x[5] for x in r], dtype=np.float32),
            offset=np.array([x[6] for x in r], dtype=np.float32),
            rotate=np.array([x[7] for x in r], dtype=bool),
            gloss=np.array([x[8] for x in r], dtype=np.float32),
        )


@dataclass
class Room:
    """A furnished room: one triangle mesh with a NYU40 class and a material per triangle.

    size: (W, D, H) metres; the room spans [0, W] x [0, D] x [0, H] in the map frame (z up).
    vertices: N x 3 float32; triangles: M x 3 uint32; triangle_labels: M uint8 NYU40 ids;
    triangle_materials: M int32 indices into ``materials``.
    objects: the placed objects (for trajectories and statistics); light_position: the point
    light under the ceiling light. ``scene()`` gives the (cached) RaycastingScene.
    """

    size: tuple[float, float, float]
    vertices: np.ndarray
    triangles: np.ndarray
    triangle_labels: np.ndarray
    triangle_materials: np.ndarray
    materials: MaterialTable
    objects: list[RoomObject]
    light_position: np.ndarray
    style_name: str
    seed: int
    layout: str = "box"
    _scene: o3d.t.geometry.RaycastingScene | None = field(default=None, repr=False, compare=False)
    _clearance: tuple | None = field(default=None, repr=False, compare=False)
    _tri_axis: np.ndarray | None = field(default=None, repr=False, compare=False)
    _packed: np.ndarray | None = field(default=None, repr=False, compare=False)

    def scene(self) -> o3d.t.geometry.RaycastingScene:
        """The RaycastingScene of the room (built once; geometry id 0 is the whole room)."""
        if self._scene is None:
            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(self.vertices, dtype=np.float32)),  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
                             o3d.core.Tensor(np.ascontiguousarray(self.triangles, dtype=np.uint32)))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
            self._scene = sc
        return self._scene

    def triangle_axis(self) -> np.ndarray:
        """Per triangle, the map axis (0, 1, 2) closest to its normal (cached)."""
        if self._tri_axis is None:
            v = self.vertices.astype(np.float64)
            tr = self.triangles.astype(np.int64)
            nrm = np.cross(v[tr[:, 1]] - v[tr[:, 0]], v[tr[:, 2]] - v[tr[:, 0]])
            self._tri_axis = np.argmax(np.abs(nrm), axis=1).astype(np.int8)
        return self._tri_axis

    def packed_materials(self) -> np.ndarray:
        """Per triangle, one float32 row with everything shading needs (cached): linear base RGB,
        color2 - base, texture offset (2), 1 / scale, contrast, emission, texture kind, the map
        axis closest to the normal, the rotate flag and the gloss (columns ``_P_*``)."""
        if self._packed is None:
            mt = self.materials
            per_mat = np.zeros((len(mt), _P_COLS), dtype=np.float32)
            per_mat[:, 0:3] = mt.base
            per_mat[:, 3:6] = mt.color2 - mt.base
            per_mat[:, _P_OFFU] = mt.offset[:, 0]
            per_mat[:, _P_OFFV] = mt.offset[:, 1]
            per_mat[:, _P_INVS] = 1.0 / mt.scale
            per_mat[:, _P_CONTRAST] = mt.contrast
            per_mat[:, _P_EMIT] = mt.emissive
            per_mat[:, _P_KIND] = mt.kind
            per_mat[:, _P_ROT] = mt.rotate
            per_mat[:, _P_GLOSS] = mt.gloss
            packed = per_mat[self.triangle_materials]
            packed[:, _P_AXIS] = self.triangle_axis()
            self._packed = packed
        return self._packed

    def mesh(self) -> o3d.t.geometry.TriangleMesh:
        """The room as an Open3D tensor mesh with triangle attributes ``labels`` and ``materials``
        and per-triangle ``colors`` (the material base colour, sRGB 0..1) for viewing."""
        m = o3d.t.geometry.TriangleMesh()
        m.vertex.positions = o3d.core.Tensor(self.vertices.astype(np.float32))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        m.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.int32))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        m.triangle.labels = o3d.core.Tensor(self.triangle_labels.astype(np.int32)[:, None])  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        m.triangle.materials = o3d.core.Tensor(self.triangle_materials[:, None])  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        m.triangle.colors = o3d.core.Tensor(
            (self.materials.base[self.triangle_materials] ** (1 / 2.2)).astype(np.float32))  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
        return m

    @property
    def labels_present(self) -> list[int]:
        """The sorted NYU40 ids of the room's geometry."""
        return sorted(int(x) for x in np.unique(self.triangle_labels))
