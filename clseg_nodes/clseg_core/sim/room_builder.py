"""Builds a furnished synthetic room (:func:`make_room`): the shell (walls, floor, ceiling, the
floor plan's extra walls, skirting boards, the ceiling light), the placement of objects against the
walls and on the floor without overlaps and with a walkable area kept free, and the assembly of a
style's furniture into one :class:`~clseg_core.sim.room.Room`. The pieces come from
:mod:`clseg_core.sim.furniture` and :mod:`clseg_core.sim.wall_items`. No ROS imports.
"""
from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from clseg_core.sim.clearance import _CLEAR_RES, _PLAN_CLEAR, _clearance_grid
from clseg_core.sim.room import (
    _BOX_V, L_CEILING, L_CHAIR, L_DOOR, L_FLOOR, L_FLOORMAT, L_LAMP, L_WALL, Room, RoomObject, _Obj, _rotz,
)
from clseg_core.sim.styles import LAYOUTS, Finish, SynthStyle, _style_key, get_style
from clseg_core.sim.wall_items import _WallItemBuilder

__all__ = ["make_room"]


class _RoomBuilder(_WallItemBuilder):
    """Builds one room: :meth:`build_shell`, :meth:`furnish`, :meth:`finish`."""

    # -- shell ------------------------------------------------------------------------------
    def build_shell(self) -> None:
        W, D, H, s = self.W, self.D, self.H, self.style
        t = 0.2
        wall_f = s.wall[self.rng.integers(len(s.wall))]
        floor_f = s.floor[self.rng.integers(len(s.floor))]
        ceil_f = s.ceiling[self.rng.integers(len(s.ceiling))]
        wm, fm, cm = self.mats.add(wall_f, jitter=0.02), self.mats.add(floor_f, jitter=0.02), self.mats.add(ceil_f, jitter=0.01)
        lr = self.layout_rng
        rise, axis = (float(lr.uniform(0.4, 1.2)), int(lr.integers(2))) if self.layout == "sloped" else (0.0, 0)
        top = H + rise
        o = self.shell
        o.box((-t, -t, -t), (W + t, D + t, 0.0), L_FLOOR, fm)
        o.box((-t, -t, H), (W + t, D + t, H + t), L_CEILING, cm)
        if rise:   # shear the ceiling slab: height H at coordinate 0 of `axis`, H + rise at the far wall
            v = o.verts[-1]
            v[:, 2] += rise * v[:, axis] / (W if axis == 0 else D)
        self.ceiling_at = lambda x, y: H + rise * ((x / W) if axis == 0 else (y / D))  # noqa: E731
        o.box((-t, -t, -t), (W + t, 0.0, top + t), L_WALL, wm)
        o.box((W, -t, -t), (W + t, D + t, top + t), L_WALL, wm)
        o.box((-t, D, -t), (W + t, D + t, top + t), L_WALL, wm)
        o.box((-t, -t, -t), (0.0, D + t, top + t), L_WALL, wm)
        lamp_xy = self._build_layout(wm)
        # skirting boards in some rooms (wall class)
        if self.rng.random() < 0.5:
            sk = self.shade_of(wm, 0.8) if self.rng.random() < 0.5 else self.hard()
            hsk = self.u(0.06, 0.1)
            o.box((0, 0, 0), (W, 0.012, hsk), L_WALL, sk)
            o.box((0, D - 0.012, 0), (W, D, hsk), L_WALL, sk)
            o.box((0, 0, 0), (0.012, D, hsk), L_WALL, sk)
            o.box((W - 0.012, 0, 0), (W, D, hsk), L_WALL, sk)
        # ceiling light (lamp class); the point light sits just below it
        lx, ly = W / 2 + self.u(-0.3, 0.3), D / 2 + self.u(-0.3, 0.3)
        if lamp_xy is not None:
            lx, ly = lamp_xy[0] + lx - W / 2, lamp_xy[1] + ly - D / 2
        hc = self.ceiling_at(lx, ly)
        lm = self.emissive((255, 250, 235), 1.2 * s.lamp_emission)
        self.light_position = np.array([lx, ly, hc - 0.1])
        lamp = _Obj("ceiling_light", L_LAMP)
        if self.rng.random() < 0.5:
            lamp.cyl((lx, ly, hc - 0.05), self.u(0.15, 0.25), 0.05, L_LAMP, lm, seg=20)
        else:
            a = self.u(0.15, 0.25)
            lamp.box((lx - a, ly - a, hc - 0.05), (lx + a, ly + a, hc), L_LAMP, lm)
        self.commit(lamp, np.eye(3), np.zeros(3), on_wall=True)

    def _build_layout(self, wall_mat: int) -> tuple[float, float] | None:
        """The floor plan's extra walls (:data:`LAYOUTS`), placed as objects so that furniture and the
        camera path keep clear of them. Returns where the ceiling light goes, None = the centre."""
        W, D, H, lr = self.W, self.D, self.H, self.layout_rng
        if self.layout == "l_shape":
            cx, cy = int(lr.integers(2)), int(lr.integers(2))          # the filled corner
            a, b = W * float(lr.uniform(0.3, 0.45)), D * float(lr.uniform(0.3, 0.45))
            x0, x1 = (0.0, a) if cx == 0 else (W - a, W)
            y0, y1 = (0.0, b) if cy == 0 else (D - b, D)
            block = _Obj("wall_block", L_WALL)
            block.box((x0, y0, 0.0), (x1, y1, H), L_WALL, wall_mat)
            self.commit(block, np.eye(3), np.zeros(3), on_wall=True)
            # the light over the middle of the free part: beside the block along the longer arm
            return ((W + a) / 2 if cx == 0 else (W - a) / 2, D / 2) if W >= D else \
                (W / 2, (D + b) / 2 if cy == 0 else (D - b) / 2)
        if self.layout == "two_rooms":
            ax = int(lr.integers(2))                                      # 0: partition at x = const
            L, M = (W, D) if ax == 0 else (D, W)
            p = L * float(lr.uniform(0.38, 0.62))
            dw = float(lr.uniform(1.0, 1.6))
            c = float(lr.uniform(0.3 + dw / 2, M - 0.3 - dw / 2)) if M > dw + 0.6 else M / 2
            dh = min(H - 0.2, float(lr.uniform(2.0, 2.2)))
            th, fw = 0.12, 0.06
            frame_mat = self.hard() if lr.random() < 0.5 else self.mats.add(Finish((238, 236, 230)))
            parts = [((p, 0.0, 0.0), (p + th, c - dw / 2, H), L_WALL, wall_mat, "partition"),
                     ((p, c + dw / 2, 0.0), (p + th, M, H), L_WALL, wall_mat, "partition"),
                     ((p, c - dw / 2, dh), (p + th, c + dw / 2, H), L_WALL, wall_mat, "partition_header"),
                     ((p - 0.02, c - dw / 2 - fw, 0.0), (p + th + 0.02, c - dw / 2, dh + fw), L_DOOR, frame_mat, "door_frame"),
                     ((p - 0.02, c + dw / 2, 0.0), (p + th + 0.02, c + dw / 2 + fw, dh + fw), L_DOOR, frame_mat, "door_frame"),
                     ((p - 0.02, c - dw / 2, dh), (p + th + 0.02, c + dw / 2, dh + fw), L_DOOR, frame_mat, "door_frame")]
            for lo, hi, label, mat, name in parts:
                ob = _Obj(name, label)
                if ax == 0:
                    ob.box(lo, hi, label, mat)
                else:
                    ob.box((lo[1], lo[0], lo[2]), (hi[1], hi[0], hi[2]), label, mat)
                if ob.verts:
                    self.commit(ob, np.eye(3), np.zeros(3), on_wall=True)
            # the light in the larger of the two rooms; the other one gets an unlit ceiling lamp
            big, small = ((p + L) / 2, p / 2) if p < L / 2 else (p / 2, (p + L) / 2)
            lamp = _Obj("ceiling_light", L_LAMP)
            q = self.u(0.15, 0.22)
            sx, sy = (small, M / 2) if ax == 0 else (M / 2, small)
            lamp.box((sx - q, sy - q, H - 0.05), (sx + q, sy + q, H), L_LAMP,
                     self.emissive((255, 250, 235), 0.6 * self.style.lamp_emission))
            self.commit(lamp, np.eye(3), np.zeros(3), on_wall=True)
            return (big, M / 2) if ax == 0 else (M / 2, big)
        return None

    # -- placement --------------------------------------------------------------------------
    def wall_frame(self, k: int, s: float, gap: float) -> tuple[np.ndarray, np.ndarray]:
        W, D = self.W, self.D
        origins = [(0, 0), (W, 0), (W, D), (0, D)]
        yaws = [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]
        R = _rotz(yaws[k])
        along, inward = R[:, 0], R[:, 1]
        t = np.array([*origins[k], 0.0]) + s * along + gap * inward
        return R, t

    def wall_len(self, k: int) -> float:
        return self.W if k % 2 == 0 else self.D

    @staticmethod
    def _transform_box(lo: np.ndarray, hi: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = (_BOX_V * (hi - lo) + lo) @ R.T + t
        return pts.min(0), pts.max(0)

    def collides(self, lo: np.ndarray, hi: np.ndarray, margin: float = 0.03, ignore_floormat: bool = True) -> bool:
        if np.any(lo[:2] < -1e-6) or hi[0] > self.W + 1e-6 or hi[1] > self.D + 1e-6 or hi[2] > self.H - 0.02:
            return True
        for ob in self.objects:
            if ignore_floormat and ob.label == L_FLOORMAT:
                continue
            if np.all(lo < ob.reserve_hi + margin) and np.all(hi > ob.reserve_lo - margin):
                return True
        return False

    def commit(self, obj: _Obj, R: np.ndarray, t: np.ndarray, on_wall: bool = False,
               central: bool = False) -> RoomObject:
        verts = np.concatenate(obj.verts) @ R.T + t
        offs = np.cumsum([0] + [len(v) for v in obj.verts[:-1]])
        tris = np.concatenate([tt + o for tt, o in zip(obj.tris, offs)])
        lo, hi = verts.min(0), verts.max(0)
        rlo, rhi = lo.copy(), hi.copy()
        for a, b in obj.reserve:
            blo, bhi = self._transform_box(a, b, R, t)
            rlo, rhi = np.minimum(rlo, blo), np.maximum(rhi, bhi)
        ro = RoomObject(obj.name, obj.label, lo, hi, rlo, rhi, verts, tris,
                        np.concatenate(obj.tri_label), np.concatenate(obj.tri_mat), on_wall, central)
        self.objects.append(ro)
        return ro

    def place_on_wall(self, obj: _Obj, gap: float = 0.01, tries: int = 40, walls: Sequence[int] | None = None,
                      s_range: tuple[float, float] | None = None, on_wall: bool = False,
                      check_walk: bool = True) -> RoomObject | None:
        lo, hi = obj.bounds()
        w = hi[0] - lo[0]
        for _ in range(tries):
            k = int(self.rng.integers(4)) if walls is None else int(walls[int(self.rng.integers(len(walls)))])
            L = self.wall_len(k)
            if s_range is None:
                if L - w - 0.1 < 0.05:
                    continue
                s = self.u(0.05, L - w - 0.05)
            else:
                s = self.u(*s_range)
            R, t = self.wall_frame(k, s - lo[0], gap - lo[1])
            blo, bhi = self._transform_box(lo, hi, R, t)
            if self.collides(blo, bhi):
                continue
            ro = self.commit(obj, R, t, on_wall=on_wall)
            if check_walk and not on_wall and not self.walkable_ok():
                self.objects.pop()
                continue
            return ro
        return None

    def place_free(self, obj: _Obj, margin: float = 0.1, tries: int = 40, check_walk: bool = True,
                   near: tuple[float, float, float] | None = None) -> RoomObject | None:
        lo, hi = obj.bounds()
        for _ in range(tries):
            yaw = float(self.rng.integers(4)) * math.pi / 2 + self.u(-0.1, 0.1) * (self.rng.random() < 0.3)
            R = _rotz(yaw)
            c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
            if near is None:
                x, y = self.u(0.3, self.W - 0.3), self.u(0.3, self.D - 0.3)
            else:
                x, y = near[0] + self.u(-near[2], near[2]), near[1] + self.u(-near[2], near[2])
            t = np.array([x, y, 0.0]) - R @ c
            blo, bhi = self._transform_box(lo, hi, R, t)
            if self.collides(blo, bhi, margin=margin, ignore_floormat=True):
                continue
            ro = self.commit(obj, R, t, central=True)
            if check_walk and not self.walkable_ok():
                self.objects.pop()
                continue
            return ro
        return None

    def walkable_ok(self) -> bool:
        clr = _clearance_grid(self.W, self.D, self.objects)
        free = (clr >= _PLAN_CLEAR).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=8)
        if n <= 1:
            return False
        area = stats[1:, cv2.CC_STAT_AREA].max() * _CLEAR_RES ** 2
        return bool(area >= max(1.0, 0.12 * self.W * self.D))

    # -- assembly ---------------------------------------------------------------------------
    def n_of(self, item: str) -> int:
        c = dict(self.style.furniture).get(item, 0.0)
        return int(math.floor(c)) + int(self.rng.random() < c - math.floor(c))

    def furnish(self) -> None:
        for _ in range(max(1, self.n_of("door"))):
            self.place_on_wall(self.b_door(), gap=0.0, on_wall=True, s_range=None)
        for _ in range(max(1, self.n_of("window"))):
            self.place_on_wall(self.b_window(), gap=0.0, on_wall=True)
        if self.n_of("kitchen"):
            k = int(self.rng.integers(4))
            kit = self.b_kitchen(self.wall_len(k) - 0.3)
            if kit is not None:
                self.place_on_wall(kit, walls=[k, (k + 2) % 4], gap=0.01)
        for _ in range(self.n_of("refrigerator")):
            self.place_on_wall(self.b_fridge(), gap=0.03)
        for _ in range(self.n_of("bed")):
            bed = self.place_on_wall(self.b_bed(), gap=0.02)
            if bed is not None:
                self.nightstands_for(bed)
        for _ in range(self.n_of("sofa")):
            sofa = self.place_on_wall(self.b_sofa(), gap=0.03)
            if sofa is not None and self.n_of("coffee_table"):
                self.coffee_table_for(sofa)
        for _ in range(self.n_of("desk")):
            self.place_on_wall(self.b_desk_set(), gap=0.02)
        for _ in range(self.n_of("dining_table")):
            if self.place_free(self.b_dining_set(), margin=0.15) is None:
                self.place_on_wall(self.b_wall_table_set(), gap=0.02)
        for _ in range(self.n_of("chair")):
            ch = _Obj("chair", L_CHAIR)
            ch.merge(self.b_chair(), self.u(-0.35, 0.35))
            self.place_on_wall(ch, gap=0.05)
        for _ in range(self.n_of("bookshelf")):
            self.place_on_wall(self.b_bookshelf(), gap=0.01)
        for _ in range(self.n_of("cabinet")):
            self.place_on_wall(self.b_cabinet(), gap=0.01)
        for _ in range(self.n_of("dresser")):
            self.place_on_wall(self.b_dresser(), gap=0.01)
        for _ in range(self.n_of("floor_lamp")):
            self.place_on_wall(self.b_floor_lamp(), gap=0.05)
        for _ in range(self.n_of("plant")):
            self.place_on_wall(self.b_plant(), gap=0.05)
        for _ in range(self.n_of("box")):
            self.place_on_wall(self.b_box_stack(), gap=0.02)
        # wall-mounted items (may hang above low furniture)
        for _ in range(self.n_of("television")):
            self.place_on_wall(self.b_wall_tv(), gap=0.0, on_wall=True)
        for _ in range(self.n_of("whiteboard")):
            self.place_on_wall(self.b_whiteboard(), gap=0.0, on_wall=True)
        for _ in range(self.n_of("shelves")):
            self.place_on_wall(self.b_shelves(), gap=0.0, on_wall=True)
        for _ in range(self.n_of("picture")):
            self.place_on_wall(self.b_picture(), gap=0.0, on_wall=True)
        for _ in range(self.n_of("floormat")):
            mat = self.b_floormat()
            lo, hi = mat.bounds()
            for _ in range(30):
                yaw = float(self.rng.integers(2)) * math.pi / 2
                R = _rotz(yaw)
                t = np.array([self.u(0.2, self.W - 0.2), self.u(0.2, self.D - 0.2), 0.0])
                blo, bhi = self._transform_box(lo, hi, R, t)
                if bhi[0] > self.W - 0.15 or bhi[1] > self.D - 0.15 or blo[0] < 0.15 or blo[1] < 0.15:
                    continue
                if any(ob.label == L_FLOORMAT and np.all(blo[:2] < ob.hi[:2]) and np.all(bhi[:2] > ob.lo[:2])
                       for ob in self.objects):
                    continue
                self.commit(mat, R, t, central=True)
                break

    def nightstands_for(self, bed: RoomObject) -> None:
        n = self.n_of("nightstand")
        if n == 0:
            return
        k = self._wall_of(bed)
        lo_s, hi_s = self._along_extent(bed, k)
        sides = [0, 1] if n >= 2 else [int(self.rng.integers(2))]
        for side in sides:
            ns = self.b_nightstand()
            lo, hi = ns.bounds()
            w = hi[0] - lo[0]
            s = lo_s - w - 0.05 if side == 0 else hi_s + 0.05
            R, t = self.wall_frame(k, s - lo[0], 0.01 - lo[1])
            blo, bhi = self._transform_box(lo, hi, R, t)
            if not self.collides(blo, bhi, margin=0.02):
                self.commit(ns, R, t)
                if not self.walkable_ok():
                    self.objects.pop()

    def coffee_table_for(self, sofa: RoomObject) -> None:
        k = self._wall_of(sofa)
        lo_s, hi_s = self._along_extent(sofa, k)
        depth = (sofa.hi - sofa.lo)[1 if k % 2 == 0 else 0]
        ct = self.b_coffee_table()
        lo, hi = ct.bounds()
        w = hi[0] - lo[0]
        s = (lo_s + hi_s) / 2 - w / 2
        R, t = self.wall_frame(k, s - lo[0], depth + 0.03 + self.u(0.35, 0.5) - lo[1])
        blo, bhi = self._transform_box(lo, hi, R, t)
        if not self.collides(blo, bhi, margin=0.1):
            self.commit(ct, R, t, central=True)
            if not self.walkable_ok():
                self.objects.pop()

    def _wall_of(self, ob: RoomObject) -> int:
        d = [ob.lo[1], self.W - ob.hi[0], self.D - ob.hi[1], ob.lo[0]]
        return int(np.argmin(d))

    def _along_extent(self, ob: RoomObject, k: int) -> tuple[float, float]:
        """The object's extent along wall k, in that wall's along-coordinate."""
        if k == 0:
            return ob.lo[0], ob.hi[0]
        if k == 1:
            return ob.lo[1], ob.hi[1]
        if k == 2:
            return self.W - ob.hi[0], self.W - ob.lo[0]
        return self.D - ob.hi[1], self.D - ob.lo[1]

    def finish(self, style_name: str, seed: int) -> Room:
        V, T, Lb, M = [], [], [], []
        sv = np.concatenate(self.shell.verts)
        offs = np.cumsum([0] + [len(v) for v in self.shell.verts[:-1]])
        V.append(sv)
        T.append(np.concatenate([t + o for t, o in zip(self.shell.tris, offs)]))
        Lb.append(np.concatenate(self.shell.tri_label))
        M.append(np.concatenate(self.shell.tri_mat))
        n = len(sv)
        for ob in self.objects:
            V.append(ob.verts)
            T.append(ob.tris + n)
            Lb.append(ob.tri_label)
            M.append(ob.tri_mat)
            n += len(ob.verts)
        return Room(size=(self.W, self.D, self.H),
                    vertices=np.concatenate(V).astype(np.float32),
                    triangles=np.concatenate(T).astype(np.uint32),
                    triangle_labels=np.concatenate(Lb).astype(np.uint8),
                    triangle_materials=np.concatenate(M).astype(np.int32),
                    materials=self.mats.table(), objects=list(self.objects),
                    light_position=self.light_position, style_name=style_name, seed=seed)


def make_room(style: SynthStyle | str, seed: int) -> Room:
    """A random furnished room of the given style.

    Size 3.5-7 m x 3.5-7 m x 2.4-3 m (a sloped ceiling rises up to 1.2 m above that); floor plan
    drawn from ``style.layouts`` (:data:`LAYOUTS`; ``box`` when empty); walls, floor, ceiling, a
    ceiling light, doors and windows, furniture along the walls and free-standing, wall-mounted
    items and small props, per ``style.furniture``. Objects never overlap, and a connected walkable
    area with room for a camera 0.5 m from every surface is kept free. Deterministic for
    (style.name, seed).
    """
    style = get_style(style)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _style_key(style), 0x5EED])
    W, D, H = rng.uniform(3.5, 7.0), rng.uniform(3.5, 7.0), rng.uniform(2.4, 3.0)
    layout, layout_rng = "box", None
    if style.layouts:   # its own stream: a style without layouts draws exactly what it drew before
        layout_rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _style_key(style), 0x1A70])
        names = [n for n, _w in style.layouts]
        unknown = sorted(set(names) - set(LAYOUTS))
        if unknown:
            raise ValueError(f"style {style.name}: unknown layouts {unknown}; known: {list(LAYOUTS)}")
        w = np.asarray([w for _n, w in style.layouts], dtype=np.float64)
        layout = names[int(layout_rng.choice(len(names), p=w / w.sum()))]
    b = _RoomBuilder(style, rng, float(W), float(D), float(H), layout, layout_rng)
    b.build_shell()
    b.furnish()
    room = b.finish(style.name, int(seed))
    room.layout = layout
    return room
