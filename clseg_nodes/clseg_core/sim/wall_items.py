"""Wall-mounted items of the synthetic rooms, each built in its local frame (x along the wall, y away
from it, z up): doors (with the clearance of their swing), windows with blinds and curtains,
pictures, whiteboards, wall TVs and shelves, and floor mats. They reuse the furniture pieces' books,
boxes and screens. No ROS imports.
"""
from __future__ import annotations

from clseg_core.sim.furniture import _FurnitureBuilder
from clseg_core.sim.room import (
    L_BLINDS, L_BOX, L_CURTAIN, L_DOOR, L_FLOORMAT, L_PICTURE, L_SHELVES, L_TV, L_WHITEBOARD, L_WINDOW, _Obj,
)
from clseg_core.sim.styles import Finish, _tex


class _WallItemBuilder(_FurnitureBuilder):
    """The wall-mounted pieces and floor mats (see the module docstring)."""

    # -- wall-mounted -----------------------------------------------------------------------
    def b_door(self) -> _Obj:
        o = _Obj("door", L_DOOR)
        dw, dh = self.u(0.8, 0.95), min(self.H - 0.15, self.u(2.0, 2.1))
        fw = 0.07
        r = self.rng.random()
        m = self.hard() if r < 0.5 else self.mats.add(Finish((238, 236, 230)) if r < 0.8 else self.style.appliance[1])
        fr = m if self.rng.random() < 0.6 else self.shade_of(m, 0.9)
        o.box((0, 0, 0), (fw, 0.03, dh + fw), L_DOOR, fr)
        o.box((fw + dw, 0, 0), (2 * fw + dw, 0.03, dh + fw), L_DOOR, fr)
        o.box((fw, 0, dh), (fw + dw, 0.03, dh + fw), L_DOOR, fr)
        o.box((fw, 0, 0), (fw + dw, 0.045, dh), L_DOOR, m)
        if self.rng.random() < 0.5:
            pm = self.shade_of(m, 0.92)
            o.box((fw + 0.12, 0.045, 0.15), (fw + dw - 0.12, 0.05, dh * 0.45), L_DOOR, pm)
            o.box((fw + 0.12, 0.045, dh * 0.52), (fw + dw - 0.12, 0.05, dh - 0.15), L_DOOR, pm)
        hm = self.appliance(1)
        hx = fw + dw - 0.08
        o.cyl((hx, 0.045, 1.0), 0.025, 0.05, L_DOOR, hm, axis=1, seg=10)
        o.box((hx - 0.12, 0.085, 0.99), (hx, 0.1, 1.01), L_DOOR, hm)
        o.reserve_box((0, 0, 0), (2 * fw + dw, 0.9, dh))
        return o

    def b_window(self) -> _Obj:
        o = _Obj("window", L_WINDOW)
        s = self.style
        ww = self.u(0.8, 1.6)
        sill = self.u(0.75, 1.0)
        top = min(self.H - 0.25, self.u(2.0, 2.3))
        fw = self.u(0.05, 0.08)
        fm = self.mats.add(Finish((238, 238, 236))) if self.rng.random() < 0.5 else self.hard()
        glass = self.emissive(s.window_view, s.window_brightness, _tex("noise", 0.5, 0.25, (s.window_view[0] * 0.8, s.window_view[1] * 0.85, s.window_view[2] * 0.9)))
        o.box((0, 0, sill), (ww, 0.012, top), L_WINDOW, glass)
        o.box((0, 0, sill), (fw, 0.06, top), L_WINDOW, fm)
        o.box((ww - fw, 0, sill), (ww, 0.06, top), L_WINDOW, fm)
        o.box((fw, 0, top - fw), (ww - fw, 0.06, top), L_WINDOW, fm)
        o.box((fw, 0, sill), (ww - fw, 0.06, sill + fw), L_WINDOW, fm)
        if self.rng.random() < 0.6:
            o.box((ww / 2 - 0.025, 0, sill), (ww / 2 + 0.025, 0.05, top), L_WINDOW, fm)
        if self.rng.random() < 0.4:
            zm = sill + (top - sill) * self.u(0.55, 0.7)
            o.box((fw, 0, zm - 0.02), (ww - fw, 0.05, zm + 0.02), L_WINDOW, fm)
        o.box((-0.05, 0, sill - 0.04), (ww + 0.05, 0.15, sill), L_WINDOW, fm)
        if self.rng.random() < s.blinds_prob:
            bm = self.mats.add(Finish(s.soft[self.rng.integers(len(s.soft))].color if self.rng.random() < 0.5
                                      else (236, 234, 228), _tex("stripes", 0.04, 0.35, rotate=True)))
            zb = top - (top - sill) * self.u(0.2, 0.6)
            o.box((fw, 0.065, zb), (ww - fw, 0.08, top - fw), L_BLINDS, bm)
            o.box((fw - 0.01, 0.06, top - fw - 0.05), (ww - fw + 0.01, 0.1, top - fw), L_BLINDS, bm)
        if self.rng.random() < s.curtain_prob:
            cm = self.soft()
            cw = self.u(0.25, 0.45)
            ctop = min(self.H - 0.05, top + self.u(0.1, 0.2))
            zb = 0.02 if self.rng.random() < 0.6 else sill - 0.15
            k = 5
            for xs in (-cw + 0.1, ww - 0.1):
                for i in range(k):
                    y0 = 0.16 + (0.035 if i % 2 else 0.0)
                    o.box((xs + i * cw / k, y0, zb), (xs + (i + 1) * cw / k + 0.005, y0 + 0.02, ctop - 0.03), L_CURTAIN, cm)
            o.cyl((-cw, 0.19, ctop - 0.03), 0.015, ww + 2 * cw, L_CURTAIN, self.appliance(), axis=0, seg=8)
        return o

    def b_picture(self) -> _Obj:
        o = _Obj("picture", L_PICTURE)
        pw, ph = self.u(0.3, 1.0), self.u(0.3, 0.8)
        zc = self.u(1.35, 1.65)
        z0 = min(zc - ph / 2, self.H - 0.25 - ph)
        fw, ft = self.u(0.02, 0.06), self.u(0.02, 0.04)
        fm = self.hard() if self.rng.random() < 0.6 else self.appliance()
        a, b = self.rng.choice(len(self.style.accent), 2, replace=False)
        kind = str(self.rng.choice(["noise", "stripes", "checker", "noise"]))
        art = self.mats.add(Finish(self.style.accent[a].color,
                                   _tex(kind, self.u(0.05, 0.3), self.u(0.5, 1.0), self.style.accent[b].color,
                                        bool(self.rng.random() < 0.5))))
        o.box((fw, 0.0, z0 + fw), (pw - fw, ft - 0.005, z0 + ph - fw), L_PICTURE, art)
        o.box((0, 0, z0), (fw, ft, z0 + ph), L_PICTURE, fm)
        o.box((pw - fw, 0, z0), (pw, ft, z0 + ph), L_PICTURE, fm)
        o.box((fw, 0, z0), (pw - fw, ft, z0 + fw), L_PICTURE, fm)
        o.box((fw, 0, z0 + ph - fw), (pw - fw, ft, z0 + ph), L_PICTURE, fm)
        return o

    def b_whiteboard(self) -> _Obj:
        o = _Obj("whiteboard", L_WHITEBOARD)
        w, h, z0 = self.u(1.2, 2.0), self.u(0.9, 1.2), self.u(0.85, 1.0)
        h = min(h, self.H - 0.3 - z0)
        board = self.mats.add(Finish((242, 242, 240), _tex("noise", 0.3, 0.03)), jitter=0.01)
        fm = self.appliance(1)
        o.box((0.02, 0, z0 + 0.02), (w - 0.02, 0.015, z0 + h - 0.02), L_WHITEBOARD, board)
        o.box((0, 0, z0), (0.02, 0.025, z0 + h), L_WHITEBOARD, fm)
        o.box((w - 0.02, 0, z0), (w, 0.025, z0 + h), L_WHITEBOARD, fm)
        o.box((0.02, 0, z0 + h - 0.02), (w - 0.02, 0.025, z0 + h), L_WHITEBOARD, fm)
        o.box((0.02, 0, z0), (w - 0.02, 0.07, z0 + 0.02), L_WHITEBOARD, fm)
        return o

    def b_wall_tv(self) -> _Obj:
        o = _Obj("television", L_TV)
        tw = self.u(0.8, 1.3)
        th = tw * 0.58
        z0 = self.u(0.9, 1.2)
        bez, scr = self.appliance(2), self.tv_screen()
        o.box((0, 0, z0), (tw, 0.05, z0 + th), L_TV, bez)
        o.box((0.015, 0.05, z0 + 0.015), (tw - 0.015, 0.054, z0 + th - 0.015), L_TV, scr)
        return o

    def b_shelves(self) -> _Obj:
        o = _Obj("shelves", L_SHELVES)
        w, d = self.u(0.6, 1.2), self.u(0.18, 0.25)
        n = int(self.rng.integers(1, 4))
        z = self.u(1.0, 1.35)
        sp = self.u(0.3, 0.36)
        m = self.hard()
        bm = self.appliance()
        for i in range(n):
            zz = z + i * sp
            if zz + 0.3 > self.H - 0.1:
                break
            o.box((0, 0, zz), (w, d, zz + 0.025), L_SHELVES, m)
            for x in (0.08, w - 0.1):
                o.box((x, 0, zz - 0.12), (x + 0.02, 0.02, zz), L_SHELVES, bm)
                o.box((x, 0.02, zz - 0.02), (x + 0.02, d * 0.7, zz), L_SHELVES, bm)
            r = self.rng.random()
            if r < 0.6:
                self.books_row(o, 0.03, w - 0.03, 0.01, zz + 0.025, sp - 0.05, d - 0.02, self.u(0.3, 0.7))
            elif r < 0.85:
                a = min(d - 0.02, self.u(0.12, 0.2))
                x0 = self.u(0.03, w - a - 0.03)
                o.box((x0, 0.01, zz + 0.025), (x0 + a, 0.01 + a, zz + 0.025 + a * 0.9), L_BOX, self.cardboard())
        return o

    def b_floormat(self) -> _Obj:
        o = _Obj("floormat", L_FLOORMAT)
        w, d = self.u(1.0, 2.2), self.u(0.7, 1.5)
        f = self.soft_pool[self.rng.integers(len(self.soft_pool))]
        kind = str(self.rng.choice(["stripes", "checker", "noise"]))
        a, b = self.rng.choice(len(self.style.accent), 2, replace=False)
        tex = _tex(kind, self.u(0.08, 0.3), self.u(0.3, 0.8), self.style.accent[b].color, bool(self.rng.random() < 0.5))
        m = self.mats.add(Finish(f.color if self.rng.random() < 0.6 else self.style.accent[a].color, tex))
        o.box((0, 0, 0), (w, d, 0.012), L_FLOORMAT, m)
        return o
