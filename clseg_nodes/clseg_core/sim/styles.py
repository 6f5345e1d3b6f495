"""Styles of the synthetic rooms: every knob of the domain shift (:class:`SynthStyle`, with its
:class:`Finish` es and :class:`Texture` s), the named :data:`STYLES`, the floor plans (:data:`LAYOUTS`)
and :func:`get_style`, which also resolves the domain-randomised and held-out names of
:mod:`clseg_core.sim.synth_random`.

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

No ROS imports.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

__all__ = ["Texture", "Finish", "SynthStyle", "STYLES", "get_style"]

RGB = tuple[float, float, float]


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
    if synth_random.is_random_name(style, synth_random.NIGHT_PREFIX):
        return synth_random.night_style(int(style[len(synth_random.NIGHT_PREFIX):]))
    if style in synth_random.HOLDOUT_STYLES:
        return synth_random.HOLDOUT_STYLES[style]
    base, sep, layout = style.partition("@")
    if sep and layout in LAYOUTS:   # e.g. holdout_office@l_shape: that style, always in that floor plan
        return replace(get_style(base), name=style, layouts=((layout, 1.0),))
    raise KeyError(f"unknown synth style {style!r}; known: {sorted(STYLES)}, "
                   f"{sorted(synth_random.HOLDOUT_STYLES)}, random_<k>, random2_<k> and night_<k> (k = 0, 1, ...), "
                   f"and STYLE@LAYOUT with a layout of {list(LAYOUTS)}")


def _style_key(style: SynthStyle) -> int:
    return zlib.crc32(style.name.encode("utf-8"))
