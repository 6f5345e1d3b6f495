"""The state of the room builder (style, random stream, room size, materials, placed objects) and the
random draws every piece of it uses: numbers, shape families and finishes from the style's palettes.
:mod:`clseg_core.sim.furniture` and :mod:`clseg_core.sim.wall_items` build the pieces on top of it,
:mod:`clseg_core.sim.room_builder` the shell, the placement and the whole room. No ROS imports.
"""
from __future__ import annotations

import numpy as np

from clseg_core.sim.room import L_WALL, RoomObject, _Materials, _Obj
from clseg_core.sim.styles import PLAIN, RGB, Finish, SynthStyle, Texture


class _BuilderBase:
    """The builder's state and its random draws (see the module docstring)."""

    def __init__(self, style: SynthStyle, rng: np.random.Generator, W: float, D: float, H: float,
                 layout: str = "box", layout_rng: np.random.Generator | None = None) -> None:
        self.style = style
        self.rng = rng
        self.W, self.D, self.H = W, D, H     # H: the lowest ceiling height (everything fits below it)
        self.layout = layout
        self.layout_rng = layout_rng if layout_rng is not None else rng
        self.mats = _Materials(rng, style.color_jitter)
        self.objects: list[RoomObject] = []
        self.shell = _Obj("shell", L_WALL)
        r = rng
        pick = lambda pal, k: [pal[i] for i in r.choice(len(pal), size=min(k, len(pal)), replace=False)]  # noqa: E731
        self.hard_pool = pick(style.hard, style.pool_size)
        self.soft_pool = pick(style.soft, style.pool_size)
        self.accent_pool = list(style.accent)
        w = np.asarray(style.shape_weights, dtype=np.float64)
        self.shape_p = w / w.sum()
        self.room_shape = str(r.choice(["boxy", "slim", "round"], p=self.shape_p))
        # a few shared book / accent materials per room (keeps the material table small)
        self.book_mats = [self.mats.add(f) for f in self.accent_pool]

    # -- helpers ----------------------------------------------------------------------------
    def u(self, a: float, b: float) -> float:
        return float(self.rng.uniform(a, b))

    def shape(self) -> str:
        if self.rng.random() < 0.7:
            return self.room_shape
        return str(self.rng.choice(["boxy", "slim", "round"], p=self.shape_p))

    def hard(self) -> int:
        return self.mats.add(self.hard_pool[self.rng.integers(len(self.hard_pool))])

    def soft(self) -> int:
        return self.mats.add(self.soft_pool[self.rng.integers(len(self.soft_pool))])

    def accent(self) -> int:
        return self.mats.add(self.accent_pool[self.rng.integers(len(self.accent_pool))])

    def appliance(self, i: int | None = None) -> int:
        pal = self.style.appliance
        return self.mats.add(pal[self.rng.integers(len(pal)) if i is None else i % len(pal)])

    def shade_of(self, mat: int, f: float) -> int:
        """A copy of material ``mat`` with the colour scaled by f (door panels, drawer fronts)."""
        row = list(self.mats.rows[mat])
        row[0] = np.clip(row[0] * f, 0, 1)
        row[1] = np.clip(row[1] * f, 0, 1)
        self.mats.rows.append(tuple(row))
        return len(self.mats.rows) - 1

    def emissive(self, color: RGB, e: float, tex: Texture = PLAIN) -> int:
        return self.mats.add(Finish(color, tex), emissive=e, jitter=0.02)
