"""Procedural indoor rooms rendered on the CPU: colour, depth, exact NYU40 labels and camera poses.

This is how clseg measures segmentation accuracy with exact ground truth and how it creates a
*domain shift*: a network trained on some :data:`STYLES` is wrong on others, while the geometry (and
therefore a voxel map fused over many views) is the same kind of room in every style.

Pipeline
    :func:`make_room` builds a room (walls, floor, ceiling and furniture of many NYU40 classes from
    boxes and cylinders, placed against the walls and on the floor without overlapping) as one
    triangle mesh with a class id and a material per triangle. :func:`trajectory` plans a smooth
    handheld-like camera path through the free space of the room. :func:`render` casts one ray per
    pixel with ``open3d.t.geometry.RaycastingScene`` and shades the hits (material colour x a
    texture evaluated at the 3D hit point, so it is view-consistent, x Lambertian light), then
    applies camera effects; depth is the z-depth of the hit with Kinect-like noise and holes.
    :func:`generate_scene` ties these together into :class:`~clseg_core.common.frames.SensorFrame` s.

Styles (:data:`STYLES`; each :class:`SynthStyle` has a ``description``)
    source_a     bright modern: off-white walls, light oak planks, light wood / white / grey boxy
                 furniture, neutral daylight, clean camera.
    source_b     Scandinavian pastel: striped pastel wallpaper, tile or checker floors, birch /
                 black / pastel slim and round furniture, cool strong directional daylight.
    target_warm  warm evening: terracotta / ochre plaster, dark walnut or red carpet, dark grained
                 wood, round shapes, plaid fabrics, tungsten lamp light, dusk windows, noisier.
    target_dark  dark low light: navy / charcoal / green walls, dark carpet, black and white-gloss
                 furniture, saturated accents, night windows, one short-range light with hard
                 shadows, high gain and strong noise, noisier depth with more dropouts.
    target_refurnished  source_a rooms with target_dark's furniture finishes (a partial shift).
    target_night        source_b rooms under target_dark's light and camera (a partial shift).
    source_* are meant for pre-training, target_* for adaptation; room geometry statistics are
    the same kind in all styles (the furniture mix differs a little).

Conventions
    Map frame: z up, floor at z = 0, the room spans [0, W] x [0, D] x [0, H] metres.
    Camera optical frame: z forward, x right, y down; ``p_map = T_map_camera @ p_camera``.
    Depth: float32 metres along the optical axis (not ray length), 0 = invalid.

Everything is deterministic for a given (style, seed). No ROS imports.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from typing import Iterator, Sequence, cast

import cv2
import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike

from clseg_core.common.frames import SensorFrame
from clseg_core.common.nyu40 import class_id

__all__ = [
    "Texture", "Finish", "SynthStyle", "STYLES", "MaterialTable", "RoomObject", "Room",
    "make_K", "make_room", "render", "trajectory", "generate_scene", "get_style",
]

RGB = tuple[float, float, float]

# ---------------------------------------------------------------------------------------------
# Style
# ---------------------------------------------------------------------------------------------

TEXTURE_KINDS: tuple[str, ...] = ("plain", "stripes", "checker", "noise", "wood", "planks", "tiles")


@dataclass(frozen=True)
class Texture:
    """A procedural texture, evaluated on the two map axes that span the surface at the hit point.

    kind: one of ``plain``, ``stripes``, ``checker``, ``noise`` (2-octave value noise, e.g. plaster,
        fabric, carpet), ``wood`` (grain bands), ``planks`` (floor boards: grain, per-board shade,
        seams), ``tiles`` (per-tile shade and grout lines).
    scale: period / cell size in metres (wood, planks: grain spacing; a board is 12 grains wide).
    contrast: 0..1, how strongly the pattern mixes in ``color2``.
    color2: second colour of the pattern, sRGB 0..255; None = a darker shade of the base colour.
    rotate: swap the two in-plane axes (horizontal instead of vertical stripes on a wall, etc.).
    """

    kind: str = "plain"
    scale: float = 0.1
    contrast: float = 0.0
    color2: RGB | None = None
    rotate: bool = False

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise ValueError(f"unknown texture kind {self.kind!r}; known: {TEXTURE_KINDS}")
        if self.scale <= 0:
            raise ValueError("texture scale must be > 0")


PLAIN = Texture()


@dataclass(frozen=True)
class Finish:
    """A surface finish: base colour (sRGB 0..255), texture and gloss (0 = matte; up to 1 = a
    strong, sharp Blinn-Phong highlight of the lights' colour, as lacquer, polished floors or
    appliances show it)."""

    color: RGB
    texture: Texture = PLAIN
    gloss: float = 0.0


@dataclass(frozen=True)
class SynthStyle:
    """Every knob of the domain shift between rendered datasets.

    Palettes (tuples of :class:`Finish`; each room draws its own subset, each object jitters the
    colour by ``color_jitter``):
        wall, floor, ceiling: the room shell.
        hard: wood / laminate / lacquer / metal of cabinets, tables, desks, shelves, bed and chair
            frames, doors and window frames -- deliberately shared by many classes, so that colour
            alone does not separate them.
        soft: fabrics of sofas, beds, pillows, curtains, blinds, rugs and cushions.
        accent: books, boxes, pictures, lamp shades, plant pots, small props.
        appliance: refrigerator, whiteboard, sink, TV bezel, handles.
    window_view, window_brightness: the emissive colour seen through the windows (day, dusk, night).
    lamp_emission: brightness of the emissive lamp shades and the ceiling light.
    shape_weights: probabilities of the furniture shape families (boxy: solid blocks and panels;
        slim: thin legs, boards; round: cylinders, pedestals, bolsters).
    Light: ``ambient`` + a directional light (``light_direction``, the direction the light travels,
        ``light_intensity``) + a point light under the ceiling light (``point_light_intensity``,
        falloff distance ``point_light_falloff_m``, shadow strength ``shadows`` 0..1), all times the
        colour ``light_tint``.
    Camera: ``exposure`` (gain), ``gamma`` (display gamma of the tone curve), ``vignetting``
        (relative fall-off at the image corner), ``blur_sigma`` (optics, pixels),
        ``color_noise_sigma`` (Gaussian sensor noise, 8-bit units).
    Depth: ``depth_noise_scale`` multiplies the Kinect noise model, ``depth_dropout`` is the
        fraction of random dropouts.
    furniture: (item, expected count) pairs; a fractional part is the chance of one more. Items:
        door, window, bed, nightstand, sofa, coffee_table, dining_table (free-standing with chairs,
        or against a wall when the room is too small), chair (a lone chair against a wall), desk,
        bookshelf, cabinet,
        dresser, floor_lamp, kitchen (base cabinets + counter + sink + wall cabinets),
        refrigerator, television, picture, whiteboard, shelves, box, floormat, plant.
    curtain_prob, blinds_prob: chance that a window gets curtains / blinds.
    pool_size: how many of the ``hard`` and ``soft`` finishes one room draws (2: a room has a
        coherent look; domain-randomised styles draw more, so objects differ from each other).
    extra_lights: further point lights without shadows, each (x, y, z as fractions of the room's
        W, D, H; intensity; fall-off distance in m; linear RGB colour r, g, b).
    jpeg_quality: 0 = none, else the colour image goes through a JPEG round trip at this quality
        (compression artefacts of a real camera pipeline).
    layouts: (layout, weight) pairs the room's floor plan is drawn from (see :data:`LAYOUTS`);
        empty = always ``box``, without drawing (the named styles' rooms stay as they were).
    """

    name: str
    description: str
    wall: tuple[Finish, ...]
    floor: tuple[Finish, ...]
    ceiling: tuple[Finish, ...]
    hard: tuple[Finish, ...]
    soft: tuple[Finish, ...]
    accent: tuple[Finish, ...]
    appliance: tuple[Finish, ...]
    window_view: RGB = (200.0, 225.0, 255.0)
    window_brightness: float = 1.0
    lamp_emission: float = 1.0
    shape_weights: tuple[float, float, float] = (0.5, 0.3, 0.2)
    color_jitter: float = 0.04
    ambient: float = 0.45
    light_direction: tuple[float, float, float] = (0.4, 0.3, -0.85)
    light_intensity: float = 0.45
    point_light_intensity: float = 0.6
    point_light_falloff_m: float = 3.0
    shadows: float = 0.6
    light_tint: RGB = (1.0, 1.0, 1.0)
    exposure: float = 1.0
    gamma: float = 2.2
    vignetting: float = 0.15
    blur_sigma: float = 0.5
    color_noise_sigma: float = 2.0
    depth_noise_scale: float = 1.0
    depth_dropout: float = 0.005
    furniture: tuple[tuple[str, float], ...] = ()
    curtain_prob: float = 0.5
    blinds_prob: float = 0.2
    pool_size: int = 2
    extra_lights: tuple[tuple[float, float, float, float, float, float, float, float], ...] = ()
    jpeg_quality: int = 0
    layouts: tuple[tuple[str, float], ...] = ()


#: Floor plans of :func:`make_room`. ``box``: one rectangular room. ``l_shape``: a full-height block
#: of wall fills one corner (30-45 % of each side), so the room is an L. ``two_rooms``: a partition
#: wall across the room (at 38-62 % of its length) with an open doorway (1.0-1.6 m wide, framed as
#: door), so the camera sees one room from the other. ``sloped``: the ceiling rises linearly from the
#: drawn height on one side by 0.4-1.2 m to the opposite side (an attic or a lean-to).
LAYOUTS = ("box", "l_shape", "two_rooms", "sloped")


def _tex(kind: str, scale: float, contrast: float, color2: RGB | None = None, rotate: bool = False) -> Texture:
    return Texture(kind, scale, contrast, color2, rotate)


_CORE_FURNITURE: tuple[tuple[str, float], ...] = (
    ("door", 1.0), ("window", 1.6), ("bed", 1.0), ("nightstand", 1.3), ("sofa", 1.0),
    ("coffee_table", 0.6), ("dining_table", 0.9), ("chair", 0.6), ("desk", 1.0), ("bookshelf", 1.4),
    ("cabinet", 1.3), ("dresser", 0.6), ("floor_lamp", 1.0), ("kitchen", 0.5),
    ("refrigerator", 0.4), ("television", 0.7), ("picture", 2.5), ("whiteboard", 0.3),
    ("shelves", 0.6), ("box", 1.5), ("floormat", 0.8), ("plant", 0.6),
)


def _counts(**over: float) -> tuple[tuple[str, float], ...]:
    d = dict(_CORE_FURNITURE)
    for k, v in over.items():
        if k not in d:
            raise KeyError(k)
        d[k] = v
    return tuple(d.items())


#: The named styles; see the module docstring and each style's ``description``.
STYLES: dict[str, SynthStyle] = {
    "source_a": SynthStyle(
        name="source_a",
        description=("Bright modern flat: off-white plain/plaster walls, light oak plank floor, "
                     "white ceiling; light oak, white and grey boxy furniture; grey/blue fabrics; "
                     "neutral daylight, high ambient, clean camera (gamma 2.2, little noise)."),
        wall=(Finish((236, 234, 228)), Finish((226, 229, 233), _tex("noise", 0.4, 0.05)),
              Finish((240, 235, 222), _tex("noise", 0.6, 0.06))),
        floor=(Finish((196, 158, 112), _tex("planks", 0.012, 0.3)),
               Finish((212, 184, 142), _tex("planks", 0.014, 0.25))),
        ceiling=(Finish((246, 246, 244)),),
        hard=(Finish((204, 170, 124), _tex("wood", 0.01, 0.25)), Finish((236, 236, 234)),
              Finish((186, 188, 190)), Finish((150, 112, 80), _tex("wood", 0.012, 0.3))),
        soft=(Finish((112, 132, 162), _tex("noise", 0.03, 0.12)), Finish((150, 150, 152), _tex("noise", 0.03, 0.1)),
              Finish((204, 192, 172), _tex("noise", 0.03, 0.1)), Finish((90, 96, 110), _tex("noise", 0.03, 0.12))),
        accent=(Finish((200, 60, 50)), Finish((40, 90, 160)), Finish((230, 190, 60)), Finish((60, 140, 90)),
                Finish((230, 230, 225)), Finish((180, 140, 95)), Finish((120, 80, 140)), Finish((40, 40, 45))),
        appliance=(Finish((238, 238, 238)), Finish((192, 194, 198)), Finish((60, 62, 66))),
        window_view=(205, 228, 255), window_brightness=1.05, lamp_emission=1.0,
        shape_weights=(0.7, 0.3, 0.0),
        ambient=0.5, light_direction=(0.35, 0.55, -0.75), light_intensity=0.45,
        point_light_intensity=0.5, point_light_falloff_m=3.5, shadows=0.5, light_tint=(1.0, 1.0, 0.98),
        exposure=1.0, gamma=2.2, vignetting=0.1, blur_sigma=0.45, color_noise_sigma=1.5,
        depth_noise_scale=1.0, depth_dropout=0.004,
        furniture=_counts(), curtain_prob=0.4, blinds_prob=0.3,
    ),
    "source_b": SynthStyle(
        name="source_b",
        description=("Scandinavian pastel: mint / light blue / pink walls with vertical-stripe "
                     "wallpaper, grey tile or black-white checker floor; birch, black and pastel "
                     "slim-legged and round furniture; mustard/teal fabrics; cool daylight from a "
                     "strong directional light, moderate noise and vignetting."),
        wall=(Finish((188, 224, 206), _tex("stripes", 0.14, 1.0, (226, 242, 232))),
              Finish((190, 210, 236), _tex("stripes", 0.1, 1.0, (232, 238, 248))),
              Finish((238, 204, 204), _tex("stripes", 0.18, 1.0, (246, 230, 226))),
              Finish((200, 222, 214))),
        floor=(Finish((168, 170, 176), _tex("tiles", 0.4, 1.0, (95, 95, 100))),
               Finish((230, 230, 226), _tex("checker", 0.3, 1.0, (45, 45, 48))),
               Finish((150, 156, 160), _tex("tiles", 0.3, 1.0, (215, 215, 210)))),
        ceiling=(Finish((240, 242, 246)), Finish((228, 236, 240))),
        hard=(Finish((226, 206, 170), _tex("wood", 0.008, 0.15)), Finish((42, 42, 44)),
              Finish((158, 190, 212)), Finish((236, 214, 176), _tex("wood", 0.01, 0.12))),
        soft=(Finish((212, 170, 58), _tex("noise", 0.025, 0.1)), Finish((58, 132, 132), _tex("noise", 0.025, 0.1)),
              Finish((182, 182, 184), _tex("checker", 0.05, 0.2)), Finish((226, 150, 140), _tex("noise", 0.025, 0.1))),
        accent=(Finish((250, 120, 90)), Finish((90, 170, 200)), Finish((250, 220, 120)), Finish((140, 190, 120)),
                Finish((245, 245, 240)), Finish((190, 150, 105)), Finish((200, 150, 200)), Finish((30, 30, 34))),
        appliance=(Finish((244, 244, 242)), Finish((170, 174, 180)), Finish((30, 30, 32))),
        window_view=(215, 235, 255), window_brightness=1.1, lamp_emission=0.9,
        shape_weights=(0.0, 0.7, 0.3),
        ambient=0.42, light_direction=(-0.6, 0.25, -0.6), light_intensity=0.7,
        point_light_intensity=0.35, point_light_falloff_m=3.0, shadows=0.4, light_tint=(0.93, 0.98, 1.08),
        exposure=1.05, gamma=2.2, vignetting=0.2, blur_sigma=0.5, color_noise_sigma=3.0,
        depth_noise_scale=1.0, depth_dropout=0.006,
        furniture=_counts(kitchen=0.6, refrigerator=0.5, plant=1.2, shelves=1.0),
        curtain_prob=0.3, blinds_prob=0.4,
    ),
    "target_warm": SynthStyle(
        name="target_warm",
        description=("Warm traditional evening: terracotta / ochre / beige plaster walls (noise, "
                     "horizontal bands), dark walnut planks or red carpet; dark walnut, mahogany and "
                     "cherry furniture with strong grain, mostly round shapes; burgundy / olive / tan "
                     "plaid fabrics; tungsten-tinted lamp light (strong point light, weak ambient), "
                     "dusk windows; stronger noise, vignetting and blur, gamma 2.0."),
        wall=(Finish((200, 122, 82), _tex("noise", 0.25, 0.18)),
              Finish((214, 170, 102), _tex("stripes", 0.25, 1.0, (196, 150, 88), rotate=True)),
              Finish((226, 200, 160), _tex("noise", 0.3, 0.15)),
              Finish((170, 96, 70), _tex("noise", 0.2, 0.2))),
        floor=(Finish((110, 70, 45), _tex("planks", 0.011, 0.4)),
               Finish((150, 40, 40), _tex("noise", 0.04, 0.25)),
               Finish((128, 84, 52), _tex("planks", 0.01, 0.45))),
        ceiling=(Finish((236, 220, 190), _tex("noise", 0.4, 0.08)),),
        hard=(Finish((96, 60, 40), _tex("wood", 0.009, 0.4)), Finish((122, 52, 36), _tex("wood", 0.008, 0.35)),
              Finish((152, 82, 50), _tex("wood", 0.01, 0.35)), Finish((70, 48, 34), _tex("wood", 0.01, 0.3))),
        soft=(Finish((122, 30, 42), _tex("checker", 0.08, 0.35, (60, 20, 24))),
              Finish((112, 110, 60), _tex("noise", 0.04, 0.2)),
              Finish((172, 120, 70), _tex("noise", 0.06, 0.15)),
              Finish((90, 60, 90), _tex("stripes", 0.05, 0.4))),
        accent=(Finish((160, 40, 30)), Finish((30, 60, 90)), Finish((200, 150, 40)), Finish((40, 90, 50)),
                Finish((220, 200, 170)), Finish((140, 100, 60)), Finish((90, 40, 70)), Finish((25, 20, 18))),
        appliance=(Finish((222, 214, 196)), Finish((150, 130, 100)), Finish((40, 34, 30))),
        window_view=(96, 84, 128), window_brightness=0.6, lamp_emission=1.4,
        shape_weights=(0.35, 0.0, 0.65),
        ambient=0.22, light_direction=(0.2, -0.5, -0.84), light_intensity=0.18,
        point_light_intensity=1.35, point_light_falloff_m=2.6, shadows=0.75, light_tint=(1.28, 0.96, 0.62),
        exposure=1.15, gamma=2.0, vignetting=0.35, blur_sigma=0.7, color_noise_sigma=5.0,
        depth_noise_scale=1.3, depth_dropout=0.008,
        furniture=_counts(bookshelf=1.8, dresser=0.9, picture=3.5, whiteboard=0.1, kitchen=0.3, floormat=1.2),
        curtain_prob=0.85, blinds_prob=0.05,
    ),
    "target_dark": SynthStyle(
        name="target_dark",
        description=("Dark moody low light: navy / charcoal / forest-green walls (plain, large "
                     "low-contrast checker), dark carpet or concrete floor, dark grey ceiling; black, "
                     "dark grey and white-gloss furniture, boxy and slim; saturated mustard / coral / "
                     "emerald fabrics; night windows; weak cool ambient, one point light with short "
                     "fall-off and hard shadows; high gain, strong sensor noise, heavy vignetting, "
                     "gamma 1.8, noisier depth with more dropouts."),
        wall=(Finish((40, 50, 82)), Finish((56, 56, 62), _tex("checker", 0.5, 0.12)),
              Finish((40, 72, 56), _tex("noise", 0.3, 0.1)), Finish((70, 62, 78))),
        floor=(Finish((62, 62, 68), _tex("noise", 0.05, 0.3)), Finish((120, 120, 118), _tex("noise", 0.35, 0.25)),
               Finish((52, 46, 44), _tex("noise", 0.04, 0.3))),
        ceiling=(Finish((92, 92, 98)), Finish((70, 72, 80))),
        hard=(Finish((30, 30, 32)), Finish((72, 72, 78)), Finish((222, 222, 220)),
              Finish((58, 44, 38), _tex("wood", 0.01, 0.2))),
        soft=(Finish((222, 180, 40), _tex("noise", 0.03, 0.12)), Finish((230, 110, 90), _tex("noise", 0.03, 0.12)),
              Finish((30, 140, 92), _tex("noise", 0.03, 0.12)), Finish((50, 50, 56), _tex("stripes", 0.04, 0.3))),
        accent=(Finish((240, 60, 80)), Finish((60, 200, 220)), Finish((250, 200, 40)), Finish((150, 230, 90)),
                Finish((240, 240, 240)), Finish((160, 120, 80)), Finish((180, 90, 220)), Finish((20, 20, 22))),
        appliance=(Finish((40, 40, 42)), Finish((200, 200, 204)), Finish((110, 112, 118))),
        window_view=(22, 28, 50), window_brightness=1.0, lamp_emission=1.2,
        shape_weights=(0.5, 0.5, 0.0),
        ambient=0.12, light_direction=(-0.3, -0.4, -0.87), light_intensity=0.12,
        point_light_intensity=1.1, point_light_falloff_m=1.6, shadows=0.9, light_tint=(0.86, 0.95, 1.18),
        exposure=1.7, gamma=1.8, vignetting=0.45, blur_sigma=0.8, color_noise_sigma=8.0,
        depth_noise_scale=1.5, depth_dropout=0.015,
        furniture=_counts(desk=1.3, whiteboard=0.5, television=1.0, plant=0.3, kitchen=0.4),
        curtain_prob=0.5, blinds_prob=0.4,
    ),
}


_LIGHT_AND_CAMERA = ("ambient", "light_direction", "light_intensity", "point_light_intensity", "point_light_falloff_m",
                     "shadows", "light_tint", "exposure", "gamma", "vignetting", "blur_sigma", "color_noise_sigma",
                     "window_view", "window_brightness", "lamp_emission")


def _derive(base: str, other: str, name: str, fields: tuple[str, ...], description: str) -> SynthStyle:
    """`base` with some fields taken from `other`: a partial domain shift."""
    b, o = STYLES[base], STYLES[other]
    return replace(b, name=name, description=description, **{f: getattr(o, f) for f in fields})


# Partial shifts (the bundled sample's targets): one of a source style's appearance groups replaced by
# target_dark's. The shipped checkpoint (models/fast_scnn_synth_dr) is 58-89 % accurate on their rooms
# (77.9 % / 71.8 % over rooms 20-31), the regime where fusing its predictions in a map and retraining
# can help; see clseg_core/sim/sample.py for the rooms the sample uses.
STYLES["target_refurnished"] = _derive(
    "source_a", "target_dark", "target_refurnished", ("hard", "soft", "accent", "appliance"),
    "A source_a flat refurnished: its walls, floors and light, with target_dark's black / white-gloss "
    "furniture and saturated fabrics and props.")
STYLES["target_night"] = _derive(
    "source_b", "target_dark", "target_night", _LIGHT_AND_CAMERA,
    "source_b rooms at night: their finishes under target_dark's light and camera (weak cool ambient, one "
    "short-range point light with hard shadows, night windows, high gain and strong noise).")


def get_style(style: str | SynthStyle) -> SynthStyle:
    """The style object for a name in :data:`STYLES`, a domain-randomised ``random_<k>`` or a
    held-out ``holdout_*`` style (:mod:`clseg_core.sim.synth_random`), or the style itself."""
    if isinstance(style, SynthStyle):
        return style
    if style in STYLES:
        return STYLES[style]
    from clseg_core.sim import synth_random   # imports this module: resolved lazily
    if synth_random.is_random_name(style):
        return synth_random.random_style(int(style[len(synth_random.RANDOM_PREFIX):]))
    if synth_random.is_random_name(style, synth_random.RANDOM2_PREFIX):
        return synth_random.random2_style(int(style[len(synth_random.RANDOM2_PREFIX):]))
    if style in synth_random.HOLDOUT_STYLES:
        return synth_random.HOLDOUT_STYLES[style]
    base, sep, layout = style.partition("@")
    if sep and layout in LAYOUTS:   # e.g. holdout_office@l_shape: that style, always in that floor plan
        return replace(get_style(base), name=style, layouts=((layout, 1.0),))
    raise KeyError(f"unknown synth style {style!r}; known: {sorted(STYLES)}, "
                   f"{sorted(synth_random.HOLDOUT_STYLES)}, random_<k> and random2_<k> (k = 0, 1, ...), "
                   f"and STYLE@LAYOUT with a layout of {list(LAYOUTS)}")


def _style_key(style: SynthStyle) -> int:
    return zlib.crc32(style.name.encode("utf-8"))


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------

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


def make_K(width: int, height: int) -> np.ndarray:
    """Pinhole intrinsics with the Kinect / ScanNet field of view (fx = fy = 0.9 * width, about
    58 deg horizontal), principal point at the image centre (pixel centres at integers)."""
    f = 0.9 * float(width)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Room generation
# ---------------------------------------------------------------------------------------------

_CLEAR_RES = 0.05      # clearance grid resolution, m
_CAM_Z = (1.2, 1.7)    # camera height range
_CLEARANCE = 0.5       # required distance camera <-> any surface
_PLAN_CLEAR = 0.66     # clearance of the planned path (slack for smoothing and hand shake)
_HARD_CLEAR = 0.56     # clearance the walker never goes below


class _RoomBuilder:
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
    dist = cv2.distanceTransform(occ, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)
    # distance from a free cell centre to the nearest occupied cell centre, minus half a cell
    # (the occupied cell's edge) -> conservative distance to the obstacle boundary
    return np.maximum(dist * _CLEAR_RES - 0.5 * _CLEAR_RES, 0.0)[1:-1, 1:-1]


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


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------

_VIEW_CACHE: dict[tuple, dict[str, np.ndarray]] = {}


def _view(K: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
    """Per-(K, size) constants: camera-frame ray directions through the pixel centres with z = 1
    (``dcam``, (H*W) x 3 float32), their lengths, the squared normalised radius for vignetting and
    the representative pixel (even row and column) of each pixel for the half-resolution shadows."""
    key = (width, height, np.asarray(K, dtype=np.float64).tobytes())
    v = _VIEW_CACHE.get(key)
    if v is None:
        u, w = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
        pix = np.stack([u.ravel(), w.ravel(), np.ones(u.size)], axis=1)
        d = pix @ Kinv.T
        d = d / d[:, 2:3]
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
        r2 = ((u - cx) ** 2 + (w - cy) ** 2) / (cx * cx + cy * cy + 1e-9)
        ys, xs = np.arange(0, height, 2), np.arange(0, width, 2)
        rep = (ys[:, None] * width + xs[None, :]).ravel()
        rep_of = ((np.arange(height)[:, None] // 2) * len(xs) + (np.arange(width)[None, :] // 2)).ravel()
        v = {"dcam": d.astype(np.float32), "dlen": np.linalg.norm(d, axis=1).astype(np.float32),
             "r2": r2.astype(np.float32), "rep": rep, "rep_of": rep_of}
        if len(_VIEW_CACHE) > 16:
            _VIEW_CACHE.clear()
        _VIEW_CACHE[key] = v
    return v


_NOISE: dict[str, np.ndarray] = {}
_NOISE_LEN = 1 << 21


def _noise(rng: np.random.Generator, kind: str, n: int) -> np.ndarray:
    """n standard-normal ("normal") or uniform [0, 1) ("uniform") float32 samples: a slice at an
    offset drawn from ``rng`` of a fixed pre-drawn bank (10x cheaper than fresh draws, and still
    deterministic for the rng). Sizes beyond the bank are drawn fresh."""
    if n > _NOISE_LEN // 2:
        return (rng.standard_normal(n, dtype=np.float32) if kind == "normal"
                else rng.random(n, dtype=np.float32))
    bank = _NOISE.get(kind)
    if bank is None:
        g = np.random.default_rng(0x5A17)
        bank = g.standard_normal(_NOISE_LEN, dtype=np.float32) if kind == "normal" else g.random(_NOISE_LEN, dtype=np.float32)
        _NOISE[kind] = bank
    off = int(rng.integers(0, _NOISE_LEN - n))
    return bank[off:off + n]


_LATTICE = np.random.default_rng(0x1A77).random((256, 256), dtype=np.float64).astype(np.float32)
_LATTICE_PAD = np.pad(_LATTICE, ((0, 1), (0, 1)), mode="wrap").ravel()   # 257 x 257, wrapped


def _hash2(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """A float in [0, 1) per integer lattice point (tiles, boards); ix, iy integral floats."""
    i = ix.astype(np.int32)
    j = iy.astype(np.int32)
    return _LATTICE_PAD[(((j * 5 - i) & 255) * 257) + ((i * 7 + j * 3) & 255)]


def _vnoise(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] (period 256 lattice cells)."""
    fu, fv = np.floor(u), np.floor(v)
    idx = (fv.astype(np.int32) & 255) * 257 + (fu.astype(np.int32) & 255)
    tu, tv = u - fu, v - fv
    tu = tu * tu * (3 - 2 * tu)
    tv = tv * tv * (3 - 2 * tv)
    lat = _LATTICE_PAD
    a = lat.take(idx)
    b = lat.take(idx + 1)
    c = lat.take(idx + 257)
    d = lat.take(idx + 258)
    b -= a
    b *= tu
    a += b
    d -= c
    d *= tu
    c += d
    c -= a
    c *= tv
    a += c
    return a


def _make_fbm_tile() -> np.ndarray:
    """Two-octave value noise, contrast-stretched to [0, 1], periodic over 64 x 64 lattice cells,
    sampled 16 x 16 per cell: a 1024 x 1024 uint8 tile (looked up instead of evaluated per pixel)."""
    lat = _LATTICE[:64, :64]
    c = np.arange(1024, dtype=np.float64) / 16.0

    def vn(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        fx, fy = np.floor(x), np.floor(y)
        ix, iy = fx.astype(np.int64), fy.astype(np.int64)
        tx, ty = x - fx, y - fy
        tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
        g = lambda i, j: lat[j & 63, i & 63]  # noqa: E731
        return ((g(ix, iy) * (1 - tx) + g(ix + 1, iy) * tx) * (1 - ty)
                + (g(ix, iy + 1) * (1 - tx) + g(ix + 1, iy + 1) * tx) * ty)

    x, y = np.meshgrid(c, c)
    f = 0.65 * vn(x, y) + 0.35 * vn(2 * x + 17, 2 * y + 5)
    return np.round(255 * np.clip(1.6 * (f - 0.5) + 0.5, 0, 1)).astype(np.uint8).ravel()


_FBM: list[np.ndarray] = []          # the tile, made on first use
_FBM_LUT = (np.arange(256, dtype=np.float32) / 255.0)


def _fbm(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Contrast-stretched two-octave value noise in [0, 1] at lattice coordinates (u, v)."""
    iu = (u * 16.0).astype(np.int32)
    iu &= 1023
    iv = (v * 16.0).astype(np.int32)
    iv &= 1023
    iv <<= 10
    iv |= iu
    if not _FBM:
        _FBM.append(_make_fbm_tile())
    return _FBM_LUT.take(_FBM[0].take(iv))


def _albedo(A: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Textured reflectance (linear RGB) at hit points ``p`` from the packed per-pixel material
    rows ``A`` (see :meth:`Room.packed_materials`). The texture coordinates are the two map
    coordinates spanning the plane closest to the triangle (view-consistent)."""
    base = A[:, 0:3]
    kind = A[:, _P_KIND].astype(np.int8)
    present = np.bincount(kind, minlength=len(TEXTURE_KINDS))
    if present[0] == len(kind):
        return np.ascontiguousarray(base)
    ax = A[:, _P_AXIS]
    u = np.where(ax == 0, p[:, 1], p[:, 0])
    v = np.where(ax == 2, p[:, 1], p[:, 2])
    u += A[:, _P_OFFU]
    v += A[:, _P_OFFV]
    rot = A[:, _P_ROT] > 0
    if rot.any():
        u, v = np.where(rot, v, u), np.where(rot, u, v)
    inv = A[:, _P_INVS]
    u *= inv
    v *= inv
    f = np.zeros(len(kind), dtype=np.float32)
    gain = None
    for kk in np.flatnonzero(present[1:]) + 1:
        s = np.flatnonzero(kind == kk)
        us, vs = u[s], v[s]
        if kk == 1:      # stripes
            f[s] = (us - np.floor(us)) < 0.5
        elif kk == 2:    # checker
            f[s] = (np.floor(us) + np.floor(vs)) % 2
        elif kk == 3:    # noise
            f[s] = _fbm(us, vs)
        elif kk == 4:    # wood: grain bands along u, warped by low-frequency noise
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (vs + 1.8 * _vnoise(us * 0.08, vs * 0.25)))
            f[s] = w * w
        elif kk == 5:    # planks: boards 12 grains wide and 100 grains long, staggered
            pv = np.floor(vs * (1 / 12.0))
            us2 = (us + _hash2(pv, pv * 0 + 3) * 120.0) * 0.01
            pu = np.floor(us2)
            if gain is None:
                gain = np.ones(len(kind), dtype=np.float32)
            gain[s] = 0.82 + 0.36 * _hash2(pv, pu)
            w = 0.5 + 0.5 * np.sin(2 * np.pi * (vs + 1.5 * _vnoise(us * 0.06, vs * 0.3)))
            seam = ((vs * (1 / 12.0) - pv) < 0.04) | ((us2 - pu) < 0.004)
            f[s] = np.where(seam, 1.0, 0.6 * w * w)
        elif kk == 6:    # tiles with grout
            iu, iv = np.floor(us), np.floor(vs)
            if gain is None:
                gain = np.ones(len(kind), dtype=np.float32)
            gain[s] = 0.92 + 0.16 * _hash2(iu, iv)
            f[s] = ((us - iu) < 0.035) | ((vs - iv) < 0.035)
    f *= A[:, _P_CONTRAST]
    alb = A[:, 3:6] * f[:, None]
    alb += base
    if gain is not None:
        alb *= gain[:, None]
    return alb


def _extra_light(style: SynthStyle, size: tuple[float, float, float], p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Linear RGB irradiance (N x 3) of ``style.extra_lights`` at hit points ``p`` with normals
    ``n``: Lambert with the same inverse-square-like fall-off as the main point light, no shadows."""
    out = np.zeros((len(p), 3), dtype=np.float32)
    for fx, fy, fz, intensity, falloff, r, g, b in style.extra_lights:
        lv = np.array([fx * size[0], fy * size[1], fz * size[2]], dtype=np.float32) - p
        ld = np.sqrt(np.einsum("ij,ij->i", lv, lv)) + 1e-6
        lam = np.clip(np.einsum("ij,ij->i", n, lv) / ld, 0.0, None)
        lam *= intensity / (1.0 + (ld * (1.0 / falloff)) ** 2)
        out += lam[:, None] * np.array([r, g, b], dtype=np.float32)
    return out


def _specular(gloss: np.ndarray, n: np.ndarray, rays: np.ndarray, to_light: np.ndarray, point: np.ndarray,
              to_sun: np.ndarray, sun: float) -> np.ndarray:
    """Blinn-Phong highlights (N) of the point light (unit direction ``to_light``, irradiance factor
    ``point`` with fall-off and shadow) and the directional light (``to_sun``, intensity ``sun``) at
    unit normals ``n`` seen along unit ``rays``; strength ``gloss``, exponent 10 + 90 gloss."""
    v = -rays
    expo = 10.0 + 90.0 * gloss
    out = np.zeros(len(gloss), dtype=np.float32)
    for ldir, scale in ((to_light, point), (np.broadcast_to(to_sun, n.shape), np.float32(sun))):
        h = ldir + v
        h /= np.linalg.norm(h, axis=1, keepdims=True) + 1e-6
        nh = np.clip(np.einsum("ij,ij->i", n, h), 0.0, 1.0)
        lit = np.einsum("ij,ij->i", n, ldir) > 0
        out += np.where(lit, nh ** expo, 0.0).astype(np.float32) * scale
    return out * gloss


def render(room: Room, style: SynthStyle | str, K: np.ndarray, T_map_camera: np.ndarray, width: int, height: int,
           rng: np.random.Generator, *, nthreads: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Renders one RGB-D frame with exact labels.

    Returns (color H x W x 3 uint8 RGB, depth H x W float32 z-depth in metres with Kinect-like noise
    and 0 = invalid, labels H x W uint8 NYU40 ids of the surface each pixel's ray hits, 0 where
    nothing is hit). Geometry and materials come from ``room``; light, camera and depth-sensor
    effects from ``style``. ``rng`` draws the sensor noise. ``nthreads`` (0 = automatic) is passed
    to the ray caster.

    Colour = (texture(material, 3D hit point) x (ambient + Lambert(directional light) + Lambert(point
    light under the ceiling light, with half-resolution ray-cast shadows)) + Blinn-Phong highlights of
    glossy finishes) x light tint, or the material's emission; then vignetting, exposure, gamma, optical blur and Gaussian noise.
    Depth = z of the hit + N(0, (0.0012 + 0.0019 (z - 0.4)^2) * depth_noise_scale); holes at the
    far side of depth discontinuities, at grazing angles (> ~80 deg), random dropouts and outside
    0.3 .. 8 m.
    """
    style = get_style(style)
    W, H = int(width), int(height)
    N = W * H
    view = _view(K, W, H)
    T = np.asarray(T_map_camera, dtype=np.float64)
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    dmap = cv2.transform(view["dcam"].reshape(N, 1, 3), R).reshape(N, 3)
    rays = np.empty((N, 6), dtype=np.float32)
    rays[:, :3] = t
    rays[:, 3:] = dmap
    scene = room.scene()
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=nthreads)
    zhit = ans["t_hit"].numpy()          # ray parameter = z-depth, as the camera-frame z of dcam is 1
    hitm = np.isfinite(zhit)
    full = bool(hitm.all())              # a closed room: every ray hits something
    hi = slice(None) if full else np.flatnonzero(hitm)
    tri = ans["primitive_ids"].numpy()[hi].astype(np.intp)
    z = zhit[hi]
    d = dmap[hi]
    n = ans["primitive_normals"].numpy()[hi]
    p = d * z[:, None]
    p += t
    dn = np.einsum("ij,ij->i", n, d)
    n *= np.where(dn > 0, np.float32(-1), np.float32(1))[:, None]   # face the camera
    cos_view = np.abs(dn) / view["dlen"][hi]

    labels = np.zeros(N, dtype=np.uint8)
    labels[hi] = room.triangle_labels.take(tri)
    A = room.packed_materials().take(tri, axis=0)

    # -- colour --------------------------------------------------------------------------------
    alb = _albedo(A, p)
    ldir = -np.asarray(style.light_direction, dtype=np.float32)
    ldir /= np.linalg.norm(ldir)
    shade = n[:, 0] * ldir[0] + n[:, 1] * ldir[1] + n[:, 2] * ldir[2]
    np.clip(shade, 0.0, None, out=shade)
    shade *= style.light_intensity
    shade += style.ambient
    lv = room.light_position.astype(np.float32) - p
    ld = np.sqrt(np.einsum("ij,ij->i", lv, lv)) + 1e-6
    lam = np.einsum("ij,ij->i", n, lv) / ld
    np.clip(lam, 0.0, None, out=lam)
    fall = style.point_light_intensity / (1.0 + (ld * (1.0 / style.point_light_falloff_m)) ** 2)
    pl = lam * fall
    vis = None
    if style.shadows > 0 and len(z):
        # shadow rays from one pixel of each 2 x 2 block, shared by the block
        rep = view["rep"]
        if full:
            rs = rep
        else:
            slot = np.full(N, -1, dtype=np.intp)
            slot[hi] = np.arange(len(z))
            rs = slot[rep]
        ok = rs >= 0
        ok[ok] = lam[rs[ok]] > 0
        sel = np.flatnonzero(ok)
        j = rs[sel]
        srays = np.empty((len(j), 6), dtype=np.float32)
        srays[:, :3] = p[j] + n[j] * np.float32(3e-3)
        srays[:, 3:] = lv[j]
        occ = scene.test_occlusions(o3d.core.Tensor.from_numpy(srays), tnear=0.0, tfar=0.97,
                                    nthreads=nthreads).numpy()
        vis_rep = np.ones(len(rep), dtype=np.float32)
        vis_rep[sel[occ]] = 1.0 - style.shadows
        vis = vis_rep[view["rep_of"][hi]]
        pl *= vis
    shade += pl
    em = A[:, _P_EMIT]
    emm = np.flatnonzero(em > 0)
    shade[emm] = em[emm]                  # emitters (window views, lamp shades, screens): no shading
    gloss = A[:, _P_GLOSS]
    spec = None
    if len(gloss) and gloss.max() > 0:    # only glossy finishes pay for the highlight
        spec = _specular(gloss, n, d / view["dlen"][hi][:, None], lv / ld[:, None],
                         fall if vis is None else fall * vis, ldir, style.light_intensity)
        spec[emm] = 0.0
    extra = _extra_light(style, room.size, p, n) if style.extra_lights else None
    if extra is not None:
        extra[emm] = 0.0
        extra *= alb                      # before `rad` (an alias of alb) is shaded in place
    rad = alb
    rad *= shade[:, None]
    if spec is not None:
        rad += spec[:, None]              # the highlight has the light's colour, not the surface's
    rad *= np.asarray(style.light_tint, dtype=np.float32)
    if extra is not None:
        rad += extra
    rad *= np.float32(style.exposure)
    if full:
        img = rad.reshape(H, W, 3)
    else:
        img = np.zeros((N, 3), dtype=np.float32)
        img[hi] = rad
        img = img.reshape(H, W, 3)
    if style.vignetting > 0:
        img *= (1.0 - style.vignetting * view["r2"])[:, :, None]
    np.clip(img, 0.0, 1.0, out=img)
    # float32 in, float32 out (cv2's MatLike result type carries no dtype)
    img = cast(np.ndarray, cv2.pow(img, 1.0 / style.gamma))
    if style.blur_sigma > 0:
        img = cast(np.ndarray, cv2.GaussianBlur(img, (0, 0), style.blur_sigma))
    img *= 255.0
    if style.color_noise_sigma > 0:
        img += _noise(rng, "normal", 3 * N).reshape(H, W, 3) * np.float32(style.color_noise_sigma)
    img += 0.5
    np.clip(img, 0, 255, out=img)
    color = img.astype(np.uint8)
    if style.jpeg_quality > 0:
        _, buf = cv2.imencode(".jpg", color[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(style.jpeg_quality)])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        assert decoded is not None              # a JPEG cv2 has just encoded
        color = np.ascontiguousarray(decoded[:, :, ::-1])

    # -- depth ---------------------------------------------------------------------------------
    if full:
        zc = z.reshape(H, W)
        cosv = cos_view.reshape(H, W)
    else:
        zc = np.zeros(N, dtype=np.float32)
        zc[hi] = z
        zc = zc.reshape(H, W)
        cosv = np.ones(N, dtype=np.float32)
        cosv[hi] = cos_view
        cosv = cosv.reshape(H, W)
    hit2 = hitm.reshape(H, W)
    u1 = _noise(rng, "uniform", N).reshape(H, W)
    u2 = _noise(rng, "uniform", N).reshape(H, W)
    big = zc if full else np.where(hit2, zc, np.float32(100.0))
    zmin = cv2.erode(big, np.ones((3, 3), np.uint8))
    edge = (big - zmin) > (0.03 + 0.04 * big)               # far side of a depth discontinuity
    holes = edge & (u1 < 0.85)
    holes |= u2 < np.clip((0.2 - cosv) * (1 / 0.12), 0.0, 1.0)  # grazing angles (> ~80 deg)
    rate = style.depth_dropout
    seeds = (u1 > 1.0 - rate / 20.0).astype(np.uint8)          # small blobs ...
    holes |= cv2.dilate(seeds, np.ones((3, 3), np.uint8)).astype(bool)
    holes |= (u2 > 1.0 - rate * 0.2) & ~edge                   # ... and single pixels
    sigma = (0.0012 + 0.0019 * (zc - 0.4) ** 2) * np.float32(style.depth_noise_scale)
    depth = zc + sigma * _noise(rng, "normal", N).reshape(H, W)
    invalid = holes | (zc < 0.3) | (zc > 8.0)
    if not full:
        invalid |= ~hit2
    depth[invalid] = 0.0
    return color, depth, labels.reshape(H, W)


# ---------------------------------------------------------------------------------------------
# Trajectory
# ---------------------------------------------------------------------------------------------

def _room_clearance(room: Room) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if room._clearance is None:
        clr = _clearance_grid(room.size[0], room.size[1], room.objects)
        gy, gx = np.gradient(clr)
        room._clearance = (clr, gx, gy)
    return room._clearance


def _sample(grid: np.ndarray, x: float, y: float) -> float:
    """Bilinear sample of a clearance-grid quantity at map (x, y)."""
    fx, fy = x / _CLEAR_RES - 0.5, y / _CLEAR_RES - 0.5
    ny, nx = grid.shape
    fx, fy = min(max(fx, 0.0), nx - 1.001), min(max(fy, 0.0), ny - 1.001)
    j, i = int(fx), int(fy)
    a, b = fx - j, fy - i
    return float((grid[i, j] * (1 - a) + grid[i, j + 1] * a) * (1 - b)
                 + (grid[i + 1, j] * (1 - a) + grid[i + 1, j + 1] * a) * b)


def _look_targets(room: Room, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    W, D, H = room.size
    pts, wts = [], []
    for ob in room.objects:
        if ob.name == "ceiling_light":
            continue
        c = (ob.lo + ob.hi) / 2
        c[2] = min(max(ob.lo[2] + 0.6 * (ob.hi[2] - ob.lo[2]), 0.3), 1.8)
        pts.append(c)
        wts.append(0.6 if ob.on_wall else (0.5 if ob.label == L_FLOORMAT else 1.0))
    for _ in range(8):   # plain wall points
        k = rng.integers(4)
        s = rng.uniform(0.2, 0.8)
        z = rng.uniform(0.8, 1.6)
        pts.append([(s * W, 0.0, z), (W, s * D, z), (s * W, D, z), (0.0, s * D, z)][k])
        wts.append(0.25)
    return np.asarray(pts, dtype=np.float64), np.asarray(wts, dtype=np.float64)


def _los(clr: np.ndarray, a: np.ndarray, b: np.ndarray, c_min: float) -> bool:
    n = max(2, int(np.linalg.norm(b - a) / 0.05))
    for s in np.linspace(0.0, 1.0, n):
        q = a + (b - a) * s
        if _sample(clr, q[0], q[1]) < c_min:
            return False
    return True


def trajectory(room: Room, n_frames: int, seed: int, fps: float = 30.0) -> list[np.ndarray]:
    """A smooth handheld-like camera path through the free space of ``room``.

    The camera walks at 0.3-0.5 m/s between random waypoints of the walkable area (velocity
    low-passed, so the path is smooth), at 1.2-1.7 m height with a slow height drift and gait bob,
    and turns (second-order, about 20-40 deg/s) towards a sequence of look-at targets: furniture,
    wall-mounted items and wall points, re-chosen every 1.5-3.5 s. Pitch follows the target,
    limited to -40..+12 deg; roll and hand shake are small smooth jitters. The camera stays
    at least 0.5 m (horizontally, and by construction vertically) from every surface.
    Returns ``n_frames`` 4 x 4 float64 T_map_camera (optical frame: z forward, x right, y down).
    """
    # separate streams, so that a shorter trajectory is a prefix of a longer one
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x7A3EC7])
    rng, rng_h, rng_look, rng_jit = (np.random.default_rng(s) for s in ss.spawn(4))
    clr, gx, gy = _room_clearance(room)
    W, D, H = room.size
    dt = 1.0 / float(fps)
    plan_c, hard_c = _PLAN_CLEAR, _HARD_CLEAR
    ok = (clr >= plan_c).astype(np.uint8)
    if not ok.any():
        plan_c = hard_c + 0.02
        ok = (clr >= plan_c).astype(np.uint8)
        if not ok.any():
            raise RuntimeError("room has no free space for a camera")
    _, lab, stats, _ = cv2.connectedComponentsWithStats(ok, connectivity=8)
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    cells = np.argwhere(lab == big)
    cell_xy = (cells[:, ::-1].astype(np.float64) + 0.5) * _CLEAR_RES

    def pick_waypoint(p: np.ndarray, history: list[np.ndarray]) -> np.ndarray:
        cand = cell_xy[rng.integers(len(cell_xy), size=min(len(cell_xy), 80))]
        dist = np.linalg.norm(cand - p, axis=1)
        best, best_score = None, -1e9
        for q, dq in zip(cand, dist):
            if dq < 0.8 or dq > 5.0:
                continue
            if not _los(clr, p, q, hard_c + 0.04):
                continue
            nov = min((np.linalg.norm(q - h) for h in history[-4:]), default=2.0)
            score = min(nov, 2.5) + 0.3 * min(dq, 3.0) + rng.uniform(0, 1.0)
            if score > best_score:
                best, best_score = q, score
        if best is not None:
            return best
        for q, dq in zip(cand, dist):   # anything reachable in a straight line
            if dq >= 0.3 and _los(clr, p, q, hard_c + 0.01):
                return q
        return p + rng.normal(0, 0.2, size=2)

    # --- positions: low-passed walker -------------------------------------------------------------
    start = cell_xy[np.argsort(-np.array([_sample(clr, *c) for c in cell_xy[::7]]))[:10] * 7]
    p = start[rng.integers(len(start))].copy()
    history = [p.copy()]
    wp = pick_waypoint(p, history)
    tau = 0.9
    band = 0.15
    alpha = 1.0 - math.exp(-dt / tau)
    ph = rng_h.uniform(0, 2 * np.pi, size=8)
    dirv = wp - p
    v = 0.4 * dirv / (np.linalg.norm(dirv) + 1e-9)
    t_wp = 0.0
    xy = np.zeros((n_frames, 2))
    for i in range(n_frames):
        tt = i * dt
        xy[i] = p
        dv = wp - p
        dl = float(np.linalg.norm(dv))
        t_wp += dt
        if dl < 0.45 or t_wp > 14.0:
            history.append(wp.copy())
            wp = pick_waypoint(p, history)
            t_wp = 0.0
            dv = wp - p
            dl = float(np.linalg.norm(dv))
        speed = 0.4 + 0.065 * math.sin(2 * np.pi * tt / 6.3 + ph[0]) + 0.03 * math.sin(2 * np.pi * tt / 2.3 + ph[1])
        vd = speed * dv / (dl + 1e-9)
        v = v + (vd - v) * alpha
        sp = float(np.linalg.norm(v))
        if sp < 0.3:  # keep walking pace through turns
            v = v * (0.3 / (sp + 1e-9)) if sp > 1e-6 else vd
        c = _sample(clr, p[0], p[1])
        if c < hard_c + band:   # soft: fade out the velocity towards obstacles inside a band
            g = np.array([_sample(gx, p[0], p[1]), _sample(gy, p[0], p[1])])
            gn = float(np.linalg.norm(g))
            if gn > 1e-9:
                g /= gn
                vn = float(v @ g)
                if vn < 0:
                    v = v - g * vn * min(1.0, (hard_c + band - c) / band)
        q = p + v * dt
        if _sample(clr, q[0], q[1]) < hard_c:
            g = np.array([_sample(gx, q[0], q[1]), _sample(gy, q[0], q[1])])
            gn = float(np.linalg.norm(g))
            if gn > 1e-9:
                g /= gn
                vn = float(v @ g)
                if vn < 0:
                    v = v - vn * g
            q = p + v * dt
            if _sample(clr, q[0], q[1]) < hard_c:
                q = p.copy()
                v *= 0.5
                t_wp = 99.0
        p = q

    # --- heights -----------------------------------------------------------------------------------
    ts = np.arange(n_frames) * dt
    h0 = rng_h.uniform(1.33, 1.55)
    zc = (h0 + 0.07 * np.sin(2 * np.pi * ts / 7.1 + ph[2]) + 0.008 * np.sin(2 * np.pi * 1.8 * ts + ph[3]))
    zc = np.clip(zc, _CAM_Z[0] + 0.02, min(_CAM_Z[1] - 0.02, H - _CLEARANCE - 0.08))

    # --- orientation: look-at targets with second-order yaw / pitch following ---------------------
    tp, tw = _look_targets(room, rng_look)

    def choose_target(pos: np.ndarray, yaw: float, prev: int, recent: np.ndarray) -> int:
        """Weighted by interest, distance (not too close), a mild preference for small turns and
        novelty: directions away from where the camera looked during the last seconds."""
        rel = tp[:, :2] - pos[None, :]
        dist = np.linalg.norm(rel, axis=1)
        heading = np.arctan2(rel[:, 1], rel[:, 0])
        ang = (heading - yaw + np.pi) % (2 * np.pi) - np.pi
        novelty = 0.5 * (1.0 - (np.cos(heading) * recent[0] + np.sin(heading) * recent[1]))
        w = (tw * (dist > 0.9) * (dist < 7.0) * np.clip(dist / 2.0, 0.3, 1.0)
             * (0.7 + 0.3 * np.cos(ang / 2) ** 2) * (0.15 + novelty))
        if 0 <= prev < len(w):
            w[prev] = 0.0
        if w.sum() <= 0:
            w = tw.copy()
        return int(rng_look.choice(len(w), p=w / w.sum()))

    p3 = np.array([xy[0, 0], xy[0, 1], zc[0]])
    yaw = rng_look.uniform(-np.pi, np.pi)
    cur = choose_target(p3[:2], yaw, -1, np.zeros(2))
    rel = tp[cur] - p3
    yaw = math.atan2(rel[1], rel[0])
    pitch = 0.0
    yaw_rate = pitch_rate = 0.0
    omega = 2.3
    max_rate = math.radians(55.0)
    dwell = rng_look.uniform(1.5, 3.5)
    tsw = 0.0
    slide = rng_look.normal(0, 0.4, size=3)
    yaws = np.zeros(n_frames)
    pitches = np.zeros(n_frames)
    for i in range(n_frames):
        p3 = np.array([xy[i, 0], xy[i, 1], zc[i]])
        tsw += dt
        if tsw > dwell:
            k0 = max(0, i - int(4.0 * fps))
            recent = np.array([np.cos(yaws[k0:i]).mean(), np.sin(yaws[k0:i]).mean()]) if i > k0 else np.zeros(2)
            cur = choose_target(p3[:2], yaw, cur, recent)
            tsw = 0.0
            dwell = rng_look.uniform(1.5, 3.5)
            slide = rng_look.normal(0, 0.4, size=3)
            slide[2] *= 0.3
        tgt = tp[cur] + slide * (tsw / dwell - 0.5)   # slow sweep across the target
        rel = tgt - p3
        hd = math.hypot(rel[0], rel[1])
        yaw_d = math.atan2(rel[1], rel[0])
        pitch_d = min(max(math.atan2(rel[2], max(hd, 0.3)) - 0.05, math.radians(-40)), math.radians(12))
        e = (yaw_d - yaw + np.pi) % (2 * np.pi) - np.pi
        yaw_rate += (omega * omega * e - 2 * omega * yaw_rate) * dt
        yaw_rate = max(-max_rate, min(max_rate, yaw_rate))
        yaw += yaw_rate * dt
        e = pitch_d - pitch
        pitch_rate += (omega * omega * e - 2 * omega * pitch_rate) * dt
        pitch += pitch_rate * dt
        yaws[i], pitches[i] = yaw, pitch

    # --- hand shake and roll -------------------------------------------------------------------------
    def jitter(amp: float, freqs: Sequence[float]) -> np.ndarray:
        out = np.zeros(n_frames)
        for f in freqs:
            out += amp * np.sin(2 * np.pi * f * ts + rng_jit.uniform(0, 2 * np.pi)) / len(freqs) ** 0.5
        return out

    roll = np.radians(jitter(2.5, [0.13, 0.31, 0.7]) + jitter(0.3, [2.1, 3.7]))
    pitches = pitches + np.radians(jitter(1.5, [0.21, 0.47]) + jitter(0.3, [1.9, 3.3]))
    yaws = yaws + np.radians(jitter(0.3, [2.3, 4.1]))
    pos = np.column_stack([xy, zc])
    pos[:, :2] += np.column_stack([jitter(0.004, [1.1, 2.3]), jitter(0.004, [1.4, 2.7])])

    poses = []
    up = np.array([0.0, 0.0, 1.0])
    for i in range(n_frames):
        cy, sy, cp, sp_ = math.cos(yaws[i]), math.sin(yaws[i]), math.cos(pitches[i]), math.sin(pitches[i])
        f = np.array([cp * cy, cp * sy, sp_])
        r = np.cross(f, up)
        r /= np.linalg.norm(r)
        dn = np.cross(f, r)
        cr, sr = math.cos(roll[i]), math.sin(roll[i])
        r2 = cr * r + sr * dn
        d2 = -sr * r + cr * dn
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = r2, d2, f, pos[i]
        poses.append(T)
    return poses


# ---------------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------------

def generate_scene(style: str | SynthStyle, seed: int, n_frames: int, width: int = 320, height: int = 240,
                   fps: float = 30.0, start_ns: int = 0) -> Iterator[SensorFrame]:
    """Frames of one room (``make_room(style, seed)``) along ``trajectory(room, n_frames, seed, fps)``.

    Each frame carries colour, z-depth (float32 m, 0 = invalid), K (:func:`make_K`), the camera pose
    and the exact NYU40 labels; stamps are ``start_ns + round(i * 1e9 / fps)``. Deterministic for
    (style, seed, n_frames, size, fps).
    """
    st = get_style(style)
    room = make_room(st, seed)
    poses = trajectory(room, n_frames, seed, fps)
    K = make_K(width, height)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, _style_key(st), 0xC0102])
    for i, T in enumerate(poses):
        color, depth, labels = render(room, st, K, T, width, height, rng)
        yield SensorFrame(stamp_ns=int(start_ns) + int(round(i * 1e9 / fps)), color=color, depth=depth,
                          K=K.copy(), T_map_camera=T, labels=labels)
