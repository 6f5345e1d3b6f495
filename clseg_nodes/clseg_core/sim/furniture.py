"""Furniture of the synthetic rooms, each piece built in its local frame (x along the wall, y away
from it, z up) from boxes and cylinders: beds, nightstands, lamps, chairs, sofas, tables with their
chairs, desks, bookshelves, cabinets, dressers, kitchens, refrigerators, boxes and plants, and the
books, boxes, lamps and TVs on them. Placing them is :mod:`clseg_core.sim.room_builder`'s. No ROS
imports.
"""
from __future__ import annotations

import math

from clseg_core.sim.builder_base import _BuilderBase
from clseg_core.sim.room import (
    L_BED, L_BOOKS, L_BOOKSHELF, L_BOX, L_CABINET, L_CHAIR, L_COUNTER, L_DESK, L_DRESSER, L_FRIDGE, L_LAMP,
    L_NIGHTSTAND, L_OTHERPROP, L_PILLOW, L_SINK, L_SOFA, L_TABLE, L_TV, _Obj,
)
from clseg_core.sim.styles import Finish, _tex


class _FurnitureBuilder(_BuilderBase):
    """The furniture pieces (see the module docstring)."""

    # -- furniture builders (local frame: x along the wall, y away from it, z up) ------------
    def legs(self, o: _Obj, w: float, d: float, h: float, label: int, mat: int, shape: str,
             inset: float = 0.03, r: float = 0.02) -> None:
        for x in (inset + r, w - inset - r):
            for y in (inset + r, d - inset - r):
                if shape == "round" or (shape == "slim" and self.rng.random() < 0.5):
                    o.cyl((x, y, 0.0), r, h, label, mat, seg=8)
                else:
                    o.box((x - r, y - r, 0.0), (x + r, y + r, h), label, mat)

    def table_lamp(self, o: _Obj, x: float, y: float, z: float) -> None:
        s = self.shape()
        base, stem = self.accent(), self.appliance()
        shade = self.emissive((250, 236, 205) if self.rng.random() < 0.7 else self.style.accent[0].color,
                              0.55 * self.style.lamp_emission, _tex("noise", 0.03, 0.1))
        hs, rs = self.u(0.25, 0.35), self.u(0.09, 0.13)
        if s == "boxy":
            o.box((x - 0.07, y - 0.07, z), (x + 0.07, y + 0.07, z + 0.05), L_LAMP, base)
            o.box((x - 0.012, y - 0.012, z + 0.05), (x + 0.012, y + 0.012, z + hs), L_LAMP, stem)
            o.box((x - rs, y - rs, z + hs - 0.04), (x + rs, y + rs, z + hs + 0.16), L_LAMP, shade)
        else:
            o.cyl((x, y, z), 0.07, 0.05, L_LAMP, base, seg=12)
            o.cyl((x, y, z + 0.05), 0.012, hs - 0.05, L_LAMP, stem, seg=6)
            o.cyl((x, y, z + hs - 0.04), rs, 0.18, L_LAMP, shade, seg=14)

    def books_row(self, o: _Obj, x0: float, x1: float, y0: float, z: float, max_h: float, max_d: float,
                  fill: float) -> None:
        x = x0
        while x < x1:
            if self.rng.random() > fill:
                x += self.u(0.03, 0.15)
                continue
            bw = self.u(0.02, 0.05)
            if x + bw > x1:
                break
            bh = min(max_h, self.u(0.15, 0.3))
            bd = min(max_d, self.u(0.14, 0.24))
            m = self.book_mats[self.rng.integers(len(self.book_mats))]
            o.box((x, y0, z), (x + bw, y0 + bd, z + bh), L_BOOKS, m)
            x += bw + (0.002 if self.rng.random() < 0.8 else self.u(0.01, 0.05))

    def books_stack(self, o: _Obj, x: float, y: float, z: float) -> None:
        for _ in range(int(self.rng.integers(1, 5))):
            bw, bd, bh = self.u(0.15, 0.25), self.u(0.2, 0.3), self.u(0.02, 0.05)
            m = self.book_mats[self.rng.integers(len(self.book_mats))]
            dx, dy = self.u(-0.02, 0.02), self.u(-0.02, 0.02)
            o.box((x + dx, y + dy, z), (x + dx + bw, y + dy + bd, z + bh), L_BOOKS, m)
            z += bh

    def cardboard(self) -> int:
        if self.rng.random() < 0.6:
            return self.mats.add(Finish((178, 138, 92)), jitter=0.06)
        return self.accent()

    def b_bed(self) -> _Obj:
        o, s = _Obj("bed", L_BED), self.shape()
        w = float(self.rng.choice([0.95, 1.4, 1.6, 1.8])) + self.u(-0.05, 0.05)
        d = self.u(1.95, 2.15)
        fr, sheet, blanket = self.hard(), self.mats.add(Finish((235, 233, 228), _tex("noise", 0.03, 0.05))), self.soft()
        zt = 0.32
        if s == "boxy":
            o.box((0, 0, 0), (w, d, zt), L_BED, fr)
        else:
            self.legs(o, w, d, 0.2, L_BED, fr, s, inset=0.0, r=0.035)
            o.box((0, 0, 0.2), (w, d, zt), L_BED, fr)
        hb = self.u(0.85, 1.2)
        o.box((0, 0, 0), (w, 0.06, hb), L_BED, fr)
        if s == "round":
            o.cyl((0, 0.03, hb), 0.045, w, L_BED, fr, axis=0, seg=10)
            for x in (0.04, w - 0.04):
                o.cyl((x, d - 0.04, 0), 0.04, 0.65, L_BED, fr, seg=10)
        o.box((0.03, 0.07, zt), (w - 0.03, d - 0.02, zt + 0.2), L_BED, sheet)
        yb = d * self.u(0.3, 0.45)
        o.box((-0.02, yb, zt - 0.03), (w + 0.02, d + 0.02, zt + 0.23), L_BED, blanket)
        n = 1 if w < 1.2 else 2
        pw = min(0.65, (w - 0.1) / n - 0.05)
        pm = self.soft() if self.rng.random() < 0.5 else self.mats.add(Finish((240, 238, 232)))
        for i in range(n):
            x0 = 0.05 + i * (w - 0.1) / n + ((w - 0.1) / n - pw) / 2
            if s == "round":
                o.cyl((x0, 0.27, zt + 0.28), 0.08, pw, L_PILLOW, pm, axis=0, seg=10)
            else:
                o.box((x0, 0.1, zt + 0.2), (x0 + pw, 0.44, zt + 0.34), L_PILLOW, pm)
        return o

    def b_nightstand(self) -> _Obj:
        o, s = _Obj("nightstand", L_NIGHTSTAND), self.shape()
        w, d, h = self.u(0.4, 0.52), self.u(0.35, 0.45), self.u(0.45, 0.6)
        m = self.hard()
        if s == "round":
            o.cyl((w / 2, d / 2, 0), min(w, d) / 2 - 0.01, h - 0.03, L_NIGHTSTAND, m, seg=16)
            o.cyl((w / 2, d / 2, h - 0.03), min(w, d) / 2, 0.03, L_NIGHTSTAND, m, seg=16)
        else:
            z0 = 0.0 if s == "boxy" else 0.14
            if z0 > 0:
                self.legs(o, w, d - 0.012, z0, L_NIGHTSTAND, m, s, inset=0.01, r=0.015)
            o.box((0, 0, z0), (w, d - 0.012, h), L_NIGHTSTAND, m)
            fm = self.shade_of(m, 0.9)
            o.box((0.025, d - 0.012, z0 + (h - z0) * 0.5), (w - 0.025, d, h - 0.03), L_NIGHTSTAND, fm)
            o.box((w / 2 - 0.03, d, h - (h - z0) * 0.27 - 0.01), (w / 2 + 0.03, d + 0.015, h - (h - z0) * 0.27 + 0.01),
                  L_NIGHTSTAND, self.appliance())
        if self.rng.random() < 0.75:
            self.table_lamp(o, w / 2 + self.u(-0.05, 0.05), d / 2, h)
        elif self.rng.random() < 0.5:
            self.books_stack(o, 0.05, 0.05, h)
        return o

    def b_floor_lamp(self) -> _Obj:
        o, s = _Obj("floor_lamp", L_LAMP), self.shape()
        x = y = 0.25
        base, pole = self.appliance(), self.appliance()
        shade = self.emissive((250, 238, 210) if self.rng.random() < 0.7 else self.style.accent[2].color,
                              0.6 * self.style.lamp_emission, _tex("noise", 0.03, 0.1))
        hp, rs, hs = self.u(1.3, 1.55), self.u(0.17, 0.23), self.u(0.25, 0.34)
        if s == "boxy":
            o.box((x - 0.14, y - 0.14, 0), (x + 0.14, y + 0.14, 0.03), L_LAMP, base)
            o.box((x - 0.015, y - 0.015, 0.03), (x + 0.015, y + 0.015, hp), L_LAMP, pole)
            o.box((x - rs, y - rs, hp - 0.05), (x + rs, y + rs, hp + hs), L_LAMP, shade)
        else:
            o.cyl((x, y, 0), 0.14, 0.03, L_LAMP, base, seg=14)
            o.cyl((x, y, 0.03), 0.015, hp - 0.03, L_LAMP, pole, seg=6)
            o.cyl((x, y, hp - 0.05), rs, hs, L_LAMP, shade, seg=16)
        return o

    def b_chair(self, seat_mat: int | None = None, frame_mat: int | None = None) -> _Obj:
        """Chair with its back at local y = 0, facing +y."""
        o, s = _Obj("chair", L_CHAIR), self.shape()
        sw, sd, sh, bh = self.u(0.42, 0.5), self.u(0.42, 0.5), self.u(0.43, 0.48), self.u(0.8, 0.95)
        fm = self.hard() if frame_mat is None else frame_mat
        cm = (self.soft() if self.rng.random() < 0.6 else fm) if seat_mat is None else seat_mat
        if s == "slim":
            self.legs(o, sw, sd, sh - 0.04, L_CHAIR, fm, s, inset=0.01, r=0.015)
            o.box((0, 0, sh - 0.04), (sw, sd, sh), L_CHAIR, fm)
            for x in (0.01, sw - 0.04):
                o.box((x, 0.0, sh), (x + 0.03, 0.03, bh), L_CHAIR, fm)
            o.box((0.01, 0.0, sh + 0.18), (sw - 0.01, 0.025, bh), L_CHAIR, fm)
            if cm != fm:
                o.box((0.02, 0.04, sh), (sw - 0.02, sd - 0.02, sh + 0.04), L_CHAIR, cm)
        elif s == "boxy":
            o.box((0, 0, 0), (sw, sd, sh - 0.05), L_CHAIR, fm)
            o.box((0, 0, sh - 0.05), (sw, sd, sh), L_CHAIR, cm)
            o.box((0, 0, sh), (sw, 0.09, bh), L_CHAIR, cm if self.rng.random() < 0.5 else fm)
        else:
            r = sw / 2
            o.cyl((sw / 2, sd / 2, 0), 0.22, 0.03, L_CHAIR, fm, seg=14)
            o.cyl((sw / 2, sd / 2, 0.03), 0.025, sh - 0.08, L_CHAIR, fm, seg=8)
            o.cyl((sw / 2, sd / 2, sh - 0.05), r, 0.05, L_CHAIR, cm, seg=18)
            o.box((sw / 2 - 0.02, sd / 2 - r, sh), (sw / 2 + 0.02, sd / 2 - r + 0.03, sh + 0.2), L_CHAIR, fm)
            o.cyl((sw / 2 - r * 0.8, sd / 2 - r + 0.02, sh + 0.2), 0.05, 1.6 * r, L_CHAIR, cm, axis=0, seg=10)
        return o

    def b_sofa(self) -> _Obj:
        o, s = _Obj("sofa", L_SOFA), self.shape()
        w, d = self.u(1.6, 2.3), self.u(0.82, 0.95)
        sh, bh, ah = 0.43, self.u(0.78, 0.9), self.u(0.55, 0.65)
        aw, bd = (self.u(0.15, 0.22), self.u(0.18, 0.25)) if s != "slim" else (0.08, 0.15)
        m = self.soft()
        cm = m if self.rng.random() < 0.6 else self.shade_of(m, 1.12)
        z0 = 0.08 if s != "slim" else 0.18
        if s == "slim":
            self.legs(o, w, d, z0, L_SOFA, self.hard(), "slim", inset=0.03, r=0.02)
        else:
            for x in (0.03, w - 0.09):
                for y in (0.03, d - 0.09):
                    o.box((x, y, 0), (x + 0.06, y + 0.06, z0), L_SOFA, self.appliance(2))
        o.box((0, 0, z0), (w, d, sh - 0.1), L_SOFA, m)
        o.box((0, 0, z0), (w, bd, bh), L_SOFA, m)
        for x in (0.0, w - aw):
            o.box((x, 0, z0), (x + aw, d, ah if s != "round" else ah - aw / 2), L_SOFA, m)
            if s == "round":
                o.cyl((x + aw / 2, 0, ah - aw / 2), aw / 2, d, L_SOFA, m, axis=1, seg=12)
        n = 2 if w < 2.0 else 3
        cw = (w - 2 * aw) / n
        for i in range(n):
            o.box((aw + i * cw + 0.005, bd, sh - 0.1), (aw + (i + 1) * cw - 0.005, d - 0.01, sh), L_SOFA, cm)
        for _ in range(int(self.rng.integers(0, 3)) + (1 if self.rng.random() < 0.5 else 0)):
            pm = self.accent() if self.rng.random() < 0.5 else self.soft()
            x0 = self.u(aw + 0.02, w - aw - 0.42)
            o.box((x0, bd, sh), (x0 + 0.4, bd + 0.13, sh + 0.4), L_PILLOW, pm)
        return o

    def b_table(self, w: float, d: float, h: float, name: str = "table", label: int = L_TABLE) -> _Obj:
        o, s = _Obj(name, label), self.shape()
        m = self.hard()
        if s == "round":
            r = min(w, d) / 2
            o.cyl((r, r, h - 0.035), r, 0.035, label, m, seg=24)
            o.cyl((r, r, 0.03), 0.05, h - 0.065, label, m, seg=10)
            o.cyl((r, r, 0), min(0.3, r * 0.6), 0.03, label, m, seg=16)
        elif s == "boxy":
            o.box((0, 0, h - 0.06), (w, d, h), label, m)
            for x in (0.05, w - 0.11):
                o.box((x, 0.05, 0), (x + 0.06, d - 0.05, h - 0.06), label, m)
        else:
            o.box((0, 0, h - 0.035), (w, d, h), label, m)
            self.legs(o, w, d, h - 0.035, label, m, "slim", inset=0.04, r=0.02)
        return o

    def b_coffee_table(self) -> _Obj:
        w, d = self.u(0.8, 1.2), self.u(0.45, 0.65)
        o = self.b_table(w, d, self.u(0.38, 0.46), "coffee_table")
        lo, hi = o.mesh_bounds()
        if self.rng.random() < 0.5:
            self.books_stack(o, lo[0] + 0.1, lo[1] + 0.05, hi[2])
        return o

    def b_dining_set(self) -> _Obj:
        w, d = self.u(1.0, 1.6), self.u(0.75, 0.95)
        table = self.b_table(w, d, self.u(0.72, 0.76), "dining_table")
        lo, hi = table.mesh_bounds()
        tw, td = hi[0] - lo[0], hi[1] - lo[1]
        g = _Obj("dining_set", L_TABLE)
        g.merge(table, 0.0, (0.6 + tw / 2, 0.6 + td / 2))
        fm, cm = self.hard(), (self.soft() if self.rng.random() < 0.5 else None)
        n_side = 2 if tw >= 1.25 else 1
        for side in (0, 1):
            for i in range(n_side):
                if self.rng.random() < 0.2:
                    continue
                ch = self.b_chair(cm if cm is not None else fm, fm)
                x = 0.6 + tw * (i + 0.5) / n_side + self.u(-0.05, 0.05)
                if side == 0:
                    g.merge(ch, self.u(-0.15, 0.15), (x, 0.6 - 0.14))
                else:
                    g.merge(ch, math.pi + self.u(-0.15, 0.15), (x, 0.6 + td + 0.14))
        if self.rng.random() < 0.4:
            self.books_stack(g, 0.6 + tw * 0.3, 0.6 + td * 0.3, hi[2])
        return g

    def b_wall_table_set(self) -> _Obj:
        """A small table against a wall with one or two chairs facing it."""
        w, d = self.u(0.7, 1.2), self.u(0.55, 0.8)
        table = self.b_table(w, d, self.u(0.72, 0.76), "table")
        lo, hi = table.mesh_bounds()
        tw, td = hi[0] - lo[0], hi[1] - lo[1]
        g = _Obj("table_set", L_TABLE)
        g.merge(table, 0.0, (tw / 2, td / 2))
        n = 2 if tw > 1.0 and self.rng.random() < 0.6 else 1
        fm = self.hard()
        for i in range(n):
            ch = self.b_chair(None, fm)
            g.merge(ch, math.pi + self.u(-0.3, 0.3), (tw * (i + 0.5) / n + self.u(-0.05, 0.05), td + self.u(0.0, 0.15)))
        if self.rng.random() < 0.4:
            self.books_stack(g, tw * 0.2, td * 0.3, hi[2])
        return g

    def b_desk_set(self) -> _Obj:
        s = self.shape()
        w, d, h = self.u(1.0, 1.6), self.u(0.55, 0.75), self.u(0.72, 0.76)
        desk = _Obj("desk", L_DESK)
        m = self.hard()
        if s == "boxy":
            desk.box((0, 0, h - 0.04), (w, d, h), L_DESK, m)
            desk.box((0, 0, 0), (0.03, d, h - 0.04), L_DESK, m)
            if self.rng.random() < 0.6:   # drawer pedestal
                desk.box((w - 0.45, 0, 0), (w, d - 0.012, h - 0.04), L_DESK, m)
                fm = self.shade_of(m, 0.9)
                for j in range(3):
                    z0 = 0.05 + j * (h - 0.1) / 3
                    desk.box((w - 0.43, d - 0.012, z0), (w - 0.02, d, z0 + (h - 0.1) / 3 - 0.02), L_DESK, fm)
            else:
                desk.box((w - 0.03, 0, 0), (w, d, h - 0.04), L_DESK, m)
            desk.box((0.03, 0.0, 0.3), (w - 0.03, 0.02, h - 0.04), L_DESK, m)
        else:
            desk.box((0, 0, h - 0.035), (w, d, h), L_DESK, m)
            self.legs(desk, w, d, h - 0.035, L_DESK, self.appliance() if self.rng.random() < 0.5 else m,
                      s, inset=0.03, r=0.022)
        r = self.rng.random()
        if r < 0.4:
            self.table_lamp(desk, w - 0.2, 0.18, h)
        if self.rng.random() < 0.6:
            self.books_stack(desk, self.u(0.05, w * 0.4), 0.05, h)
        if self.rng.random() < 0.25:
            bx = self.cardboard()
            a = self.u(0.15, 0.3)
            desk.box((w * 0.55, 0.05, h), (w * 0.55 + a, 0.05 + a, h + a * 0.8), L_BOX, bx)
        g = _Obj("desk_set", L_DESK)
        g.merge(desk, 0.0, (w / 2, d / 2))
        if self.rng.random() < 0.9:
            ch = self.b_chair()
            g.merge(ch, math.pi + self.u(-0.3, 0.3), (w / 2 + self.u(-0.15, 0.15), d + self.u(0.05, 0.2)))
        return g

    def b_bookshelf(self) -> _Obj:
        o, s = _Obj("bookshelf", L_BOOKSHELF), self.shape()
        w, d, h = self.u(0.6, 1.2), self.u(0.28, 0.38), self.u(1.5, min(2.1, self.H - 0.3))
        m = self.hard()
        t = 0.022
        nlev = max(3, int(round((h - 0.1) / 0.34)))
        gap = (h - 0.08 - t) / nlev
        if s == "slim":     # open metal-post shelving
            pm = self.appliance()
            for x in (0, w - 0.025):
                for y in (0, d - 0.025):
                    o.box((x, y, 0), (x + 0.025, y + 0.025, h), L_BOOKSHELF, pm)
        else:
            o.box((0, 0, 0), (t, d, h), L_BOOKSHELF, m)
            o.box((w - t, 0, 0), (w, d, h), L_BOOKSHELF, m)
            o.box((0, 0, h - t), (w, d, h), L_BOOKSHELF, m)
            o.box((t, 0, 0), (w - t, 0.012, h - t), L_BOOKSHELF, self.shade_of(m, 0.85))
            o.box((t, 0.012, 0), (w - t, d, 0.08), L_BOOKSHELF, m)
        for i in range(nlev):
            z = 0.08 + i * gap
            if i > 0 or s == "slim":
                o.box((t if s != "slim" else 0, 0.012, z), (w - t if s != "slim" else w, d, z + t), L_BOOKSHELF, m)
            zt = z + t
            r = self.rng.random()
            if r < 0.75:
                self.books_row(o, t + 0.01, w - t - 0.01, 0.02, zt, gap - t - 0.02, d - 0.05, self.u(0.5, 0.95))
            elif r < 0.9:
                a = min(gap - t - 0.03, self.u(0.2, 0.3))
                x0 = self.u(t + 0.01, max(t + 0.02, w - t - a - 0.01))
                o.box((x0, 0.03, zt), (x0 + a, min(d - 0.02, 0.03 + a * 1.2), zt + a), L_BOX, self.cardboard())
        return o

    def b_cabinet(self, tall: bool | None = None) -> _Obj:
        o, s = _Obj("cabinet", L_CABINET), self.shape()
        tall = self.rng.random() < 0.4 if tall is None else tall
        w, d = self.u(0.5, 1.2), self.u(0.4, 0.6)
        h = self.u(1.6, min(2.1, self.H - 0.3)) if tall else self.u(0.75, 0.95)
        m = self.hard()
        z0 = 0.08 if s != "slim" else 0.15
        if s == "slim":
            self.legs(o, w, d - 0.015, z0, L_CABINET, self.appliance(), s, inset=0.02, r=0.015)
        else:
            o.box((0.04, 0.0, 0), (w - 0.04, d - 0.06, z0), L_CABINET, self.shade_of(m, 0.7))
        o.box((0, 0, z0), (w, d - 0.015, h), L_CABINET, m)
        n = 1 if w < 0.65 else 2
        dm = self.shade_of(m, self.u(0.85, 1.1))
        hm = self.appliance()
        for i in range(n):
            x0, x1 = i * w / n + 0.005, (i + 1) * w / n - 0.005
            o.box((x0, d - 0.015, z0 + 0.01), (x1, d, h - 0.01), L_CABINET, dm)
            hx = x1 - 0.05 if (i == 0 and n == 2) or n == 1 else x0 + 0.03
            hz = (z0 + h) / 2 if tall else h - 0.15
            if s == "round":
                o.cyl((hx + 0.01, d, hz), 0.012, 0.025, L_CABINET, hm, axis=1, seg=8)
            else:
                o.box((hx, d, hz - 0.06), (hx + 0.02, d + 0.025, hz + 0.06), L_CABINET, hm)
        if not tall:
            self.on_top(o, w, d - 0.015, h)
        return o

    def on_top(self, o: _Obj, w: float, d: float, h: float) -> None:
        r = self.rng.random()
        if r < 0.25:
            self.table_lamp(o, self.u(0.15, max(0.16, w - 0.15)), d / 2, h)
        elif r < 0.45:
            self.books_stack(o, self.u(0.02, max(0.03, w - 0.28)), 0.05, h)
        elif r < 0.6:
            a = min(w - 0.05, self.u(0.2, 0.4))
            o.box((0.03, 0.03, h), (0.03 + a, min(d, 0.03 + a), h + a * 0.7), L_BOX, self.cardboard())
        elif r < 0.75:
            self.tv_on(o, w, d, h)

    def tv_on(self, o: _Obj, w: float, d: float, h: float) -> None:
        tw = min(w - 0.05, self.u(0.6, 1.1))
        if tw < 0.4:
            return
        th = tw * 0.58
        bez, scr = self.appliance(2), self.tv_screen()
        x0 = (w - tw) / 2
        o.box((w / 2 - 0.15, d / 2 - 0.1, h), (w / 2 + 0.15, d / 2 + 0.1, h + 0.02), L_TV, bez)
        o.box((w / 2 - 0.03, d / 2 - 0.02, h + 0.02), (w / 2 + 0.03, d / 2 + 0.01, h + 0.1), L_TV, bez)
        o.box((x0, d / 2 - 0.05, h + 0.08), (x0 + tw, d / 2, h + 0.08 + th), L_TV, bez)
        o.box((x0 + 0.015, d / 2, h + 0.095), (x0 + tw - 0.015, d / 2 + 0.004, h + 0.065 + th), L_TV, scr)

    def tv_screen(self) -> int:
        if self.rng.random() < 0.6:
            return self.mats.add(Finish((18, 20, 24)), jitter=0.02)
        col = (80, 120, 170) if self.rng.random() < 0.5 else (150, 110, 90)
        return self.emissive(col, 0.5, _tex("noise", 0.08, 0.5))

    def b_dresser(self) -> _Obj:
        o, s = _Obj("dresser", L_DRESSER), self.shape()
        w, d, h = self.u(0.8, 1.4), self.u(0.45, 0.55), self.u(0.75, 1.05)
        m = self.hard()
        z0 = 0.05 if s != "slim" else 0.15
        if s == "slim":
            self.legs(o, w, d - 0.015, z0, L_DRESSER, m, s, inset=0.02, r=0.018)
        o.box((0, 0, 0 if s != "slim" else z0), (w, d - 0.015, h), L_DRESSER, m)
        fm = self.shade_of(m, self.u(0.85, 1.1))
        km = self.appliance()
        rows = int(self.rng.integers(3, 5))
        rh = (h - z0 - 0.03) / rows
        for j in range(rows):
            zz = z0 + 0.01 + j * rh
            cols = 2 if (j == rows - 1 and w > 1.0) else 1
            for c in range(cols):
                x0, x1 = 0.02 + c * (w - 0.04) / cols, 0.02 + (c + 1) * (w - 0.04) / cols - 0.01
                o.box((x0, d - 0.015, zz), (x1, d, zz + rh - 0.012), L_DRESSER, fm)
                xm = (x0 + x1) / 2
                if s == "round":
                    o.cyl((xm, d, zz + rh / 2), 0.015, 0.02, L_DRESSER, km, axis=1, seg=8)
                else:
                    o.box((xm - 0.06, d, zz + rh / 2 - 0.01), (xm + 0.06, d + 0.02, zz + rh / 2 + 0.01), L_DRESSER, km)
        self.on_top(o, w, d - 0.015, h)
        return o

    def b_kitchen(self, max_len: float) -> _Obj | None:
        lk = min(max_len, self.u(1.4, 2.6))
        if lk < 1.0:
            return None
        o = _Obj("kitchen", L_COUNTER)
        m = self.hard()
        dm = self.shade_of(m, self.u(0.85, 1.1))
        hm = self.appliance()
        d, h = 0.6, 0.86
        o.box((0.05, 0, 0), (lk - 0.05, d - 0.07, 0.1), L_CABINET, self.shade_of(m, 0.6))
        o.box((0, 0, 0.1), (lk, d - 0.02, h), L_CABINET, m)
        n = max(2, int(round(lk / 0.55)))
        for i in range(n):
            x0, x1 = i * lk / n + 0.004, (i + 1) * lk / n - 0.004
            o.box((x0, d - 0.02, 0.11), (x1, d, h - 0.01), L_CABINET, dm)
            o.box((x0 + 0.04, d, h - 0.09), (x1 - 0.04, d + 0.02, h - 0.07), L_CABINET, hm)
        top = self.mats.add(self.style.hard[self.rng.integers(len(self.style.hard))] if self.rng.random() < 0.5
                            else Finish((60, 60, 62), _tex("noise", 0.05, 0.3)))
        o.box((-0.01, 0, h), (lk + 0.01, d + 0.03, h + 0.04), L_COUNTER, top)
        # sink: basin rim + faucet
        sm = self.appliance(1)
        sx = self.u(0.1, lk - 0.7)
        o.box((sx, 0.1, h + 0.04), (sx + 0.55, 0.52, h + 0.06), L_SINK, sm)
        o.box((sx + 0.04, 0.14, h + 0.06), (sx + 0.51, 0.48, h + 0.062), L_SINK, self.shade_of(sm, 0.55))
        o.cyl((sx + 0.275, 0.06, h + 0.04), 0.018, 0.28, L_SINK, sm, seg=8)
        o.cyl((sx + 0.275, 0.06, h + 0.29), 0.013, 0.17, L_SINK, sm, axis=1, seg=8)
        # wall cabinets
        if self.rng.random() < 0.65:
            z0, z1 = 1.45, min(self.H - 0.15, 2.15)
            o.box((0, 0, z0), (lk, 0.33, z1), L_CABINET, m)
            for i in range(n):
                x0, x1 = i * lk / n + 0.004, (i + 1) * lk / n - 0.004
                o.box((x0, 0.33, z0 + 0.01), (x1, 0.345, z1 - 0.01), L_CABINET, dm)
                o.box((x0 + 0.04, 0.345, z0 + 0.05), (x1 - 0.04, 0.36, z0 + 0.07), L_CABINET, hm)
        return o

    def b_fridge(self) -> _Obj:
        o = _Obj("refrigerator", L_FRIDGE)
        w, d, h = self.u(0.6, 0.8), self.u(0.62, 0.72), self.u(1.7, min(1.95, self.H - 0.3))
        m = self.appliance(int(self.rng.integers(2)))
        o.box((0, 0, 0), (w, d - 0.03, h), L_FRIDGE, m)
        dm = self.shade_of(m, 0.95)
        zf = h * self.u(0.3, 0.4) if self.rng.random() < 0.5 else h * 0.65
        o.box((0.005, d - 0.03, 0.02), (w - 0.005, d, zf - 0.005), L_FRIDGE, dm)
        o.box((0.005, d - 0.03, zf + 0.005), (w - 0.005, d, h - 0.005), L_FRIDGE, dm)
        hm = self.appliance(2)
        o.box((w - 0.07, d, zf - 0.35 if zf > 0.5 else 0.1), (w - 0.05, d + 0.04, zf - 0.05), L_FRIDGE, hm)
        o.box((w - 0.07, d, zf + 0.05), (w - 0.05, d + 0.04, min(h - 0.05, zf + 0.45)), L_FRIDGE, hm)
        return o

    def b_box_stack(self) -> _Obj:
        o = _Obj("box", L_BOX)
        a = self.u(0.3, 0.6)
        z = 0.0
        w0 = a
        for i in range(int(self.rng.integers(1, 4))):
            bw, bd, bh = w0 * self.u(0.8, 1.0), w0 * self.u(0.7, 1.0), w0 * self.u(0.5, 0.9)
            x0 = (a - bw) / 2 + self.u(-0.02, 0.02)
            o.box((x0, 0.0, z), (x0 + bw, bd, z + bh), L_BOX, self.cardboard())
            z += bh
            w0 = bw * self.u(0.7, 0.95)
        return o

    def b_plant(self) -> _Obj:
        o = _Obj("plant", L_OTHERPROP)
        r, h = self.u(0.12, 0.2), self.u(0.25, 0.4)
        o.cyl((0.25, 0.25, 0), r, h, L_OTHERPROP, self.accent(), seg=14)
        g = self.mats.add(Finish((62, 110, 52), _tex("noise", 0.05, 0.4)), jitter=0.1)
        z = h
        for i in range(int(self.rng.integers(2, 4))):
            rr = r * self.u(1.1, 1.7) * (1 - 0.2 * i)
            hh = self.u(0.2, 0.35)
            o.cyl((0.25, 0.25, z), rr, hh, L_OTHERPROP, g, seg=9)
            z += hh * 0.8
        return o
