"""Domain-randomised room styles (Tobin et al. 2017) for pre-training, and a held-out style family.

A network pre-trained on a few hand-made styles learns those styles' colours ("off-white is wall"),
not what a wall is. :func:`random_style` draws every appearance knob of a
:class:`~clseg_core.sim.styles.SynthStyle` at random, so that across many rooms colour, texture and light
carry no class information and the network has to use shape, layout and context:

    finishes     wall, floor, ceiling, hard, soft, accent and appliance palettes of random colours
                 (half of the wall / ceiling / floor draws near-neutral, as real rooms mostly are;
                 the rest anywhere in the gamut) and random textures of every kind (plain, stripes,
                 checks, value noise for plaster / fabric / prints, wood grain, planks, tiles) with
                 random scale, contrast, second colour and orientation; a room draws 2-5 finishes
                 per furniture palette and jitters each object's colour, so objects differ.
    light        ambient, a directional light, the ceiling point light and 0-3 further point lights,
                 each with its own intensity, fall-off and colour temperature (2200-8000 K);
                 shadow strength; window views from night to bright day.
    camera       exposure, white-balance error, gamma, vignetting, blur, sensor noise, JPEG
                 quality, depth noise and dropouts.
    furniture    shape-family weights and per-item counts scaled by 0.4-1.6.

Room geometry comes from :func:`clseg_core.sim.room_builder.make_room` as for every style: ``random_<k>`` rooms
are one rectangular box (3.5-7 m x 3.5-7 m x 2.4-3 m) of matte finishes -- the family the shipped
checkpoint was pre-trained on, kept as it was so that its recipe still reproduces it.
``random2_<k>`` (:func:`random2_style`) is ``random_<k>`` with the same appearance draws plus, from a
stream of its own, floor plans (box 40 %, L-shaped, two rooms joined by a doorway, sloped ceiling
20 % each; :data:`clseg_core.sim.styles.LAYOUTS`) and gloss (lacquered furniture, polished floors,
appliances: a Blinn-Phong highlight of strength 0.1-0.7 on a share of the finishes).

Names: ``random_<k>`` is :func:`random_style` (k), ``random2_<k>`` :func:`random2_style` (k)
(deterministic per k); :func:`clseg_core.sim.styles.get_style` resolves such names. :data:`HOLDOUT_STYLES` are hand-made styles used only to *report* how the
pre-trained network does on styles it never saw (never in a pre-training bank, never used to tune).
No ROS imports.
"""
from __future__ import annotations

import colorsys
import math
from dataclasses import replace
from typing import Any

import numpy as np

from clseg_core.sim.styles import _CORE_FURNITURE, TEXTURE_KINDS, Finish, SynthStyle, Texture, _counts, _tex

__all__ = ["RANDOM_PREFIX", "RANDOM2_PREFIX", "NIGHT_PREFIX", "random_style", "random2_style", "night_style",
           "is_random_name",
           "HOLDOUT_STYLES", "color_temperature_rgb"]

RANDOM_PREFIX = "random_"
RANDOM2_PREFIX = "random2_"
NIGHT_PREFIX = "night_"
# random2: floor plans and, per palette, the share of glossy finishes
RANDOM2_LAYOUTS = (("box", 0.4), ("l_shape", 0.2), ("two_rooms", 0.2), ("sloped", 0.2))
_GLOSSY_SHARE = {"wall": 0.1, "floor": 0.35, "ceiling": 0.0, "hard": 0.4, "soft": 0.05, "accent": 0.3,
                 "appliance": 0.7}

# texture scale ranges per kind (m); contrast ranges
_TEX_SCALE = {"stripes": (0.03, 0.35), "checker": (0.04, 0.6), "noise": (0.02, 0.6), "wood": (0.006, 0.015),
              "planks": (0.009, 0.016), "tiles": (0.15, 0.6)}
_TEX_CONTRAST = {"stripes": (0.15, 1.0), "checker": (0.1, 1.0), "noise": (0.05, 0.5), "wood": (0.1, 0.5),
                 "planks": (0.15, 0.5), "tiles": (0.3, 1.0)}


def is_random_name(name: str, prefix: str = RANDOM_PREFIX) -> bool:
    """True for names of the form ``<prefix><non-negative integer>`` (``random_<k>`` by default)."""
    return name.startswith(prefix) and name[len(prefix):].isdigit()


def color_temperature_rgb(kelvin: float) -> tuple[float, float, float]:
    """Relative linear RGB of a black body at ``kelvin`` (1000-40000 K), normalised to mean 1
    (the usual fitted approximation of the Planckian locus, good enough for light tints)."""
    t = min(max(kelvin, 1000.0), 40000.0) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * math.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10) - 305.0447927307)
    rgb = np.clip(np.array([r, g, b]) / 255.0, 0.0, 1.0) ** 2.2
    rgb /= rgb.mean()
    return float(rgb[0]), float(rgb[1]), float(rgb[2])


def _vec3(a: np.ndarray) -> tuple[float, float, float]:
    """The three entries of a length-3 array as floats."""
    x, y, z = (float(v) for v in a)
    return x, y, z


def _color(rng: np.random.Generator, neutral: float = 0.0, v_range: tuple[float, float] = (0.08, 1.0)) -> tuple[float, float, float]:
    """An sRGB colour: with probability ``neutral`` a low-saturation one, else anywhere in HSV."""
    h = rng.random()
    s = rng.uniform(0.0, 0.18) if rng.random() < neutral else rng.random() ** 0.8
    v = rng.uniform(*v_range)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (255.0 * r, 255.0 * g, 255.0 * b)


def _texture(rng: np.random.Generator, kinds: tuple[str, ...], p_plain: float) -> Texture:
    if rng.random() < p_plain:
        return Texture()
    kind = str(rng.choice(kinds))
    lo, hi = _TEX_SCALE[kind]
    scale = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    contrast = float(rng.uniform(*_TEX_CONTRAST[kind]))
    color2 = None if rng.random() < 0.5 else _color(rng)
    return _tex(kind, scale, contrast, color2, rotate=bool(rng.random() < 0.5))


def _finishes(rng: np.random.Generator, n: int, kinds: tuple[str, ...], p_plain: float, neutral: float = 0.0,
              v_range: tuple[float, float] = (0.08, 1.0)) -> tuple[Finish, ...]:
    return tuple(Finish(_color(rng, neutral, v_range), _texture(rng, kinds, p_plain)) for _ in range(n))


_ALL = tuple(k for k in TEXTURE_KINDS if k != "plain")
_SURFACE = ("stripes", "checker", "noise", "tiles")
_FLOOR = ("noise", "planks", "tiles", "checker", "wood")
_HARD = ("wood", "noise", "stripes", "checker")
_SOFT = ("noise", "stripes", "checker")


def random_style(k: int) -> SynthStyle:
    """The k-th domain-randomised style (``random_<k>``); deterministic for k."""
    rng = np.random.default_rng([int(k) & 0xFFFFFFFF, 0xD0A1, 0x2A7D])
    u = lambda a, b: float(rng.uniform(a, b))  # noqa: E731
    temp = u(2200, 8000)
    wb = np.exp(rng.normal(0.0, 0.08, size=3))            # white-balance error of the camera
    tint = np.asarray(color_temperature_rgb(temp)) * wb
    lights = []
    for _ in range(int(rng.integers(0, 4))):
        c = color_temperature_rgb(u(2200, 8000))
        lights.append((u(0.1, 0.9), u(0.1, 0.9), u(0.3, 0.95), u(0.15, 0.9), u(1.0, 4.0), *c))
    down = rng.normal(size=3)
    down[2] = -abs(down[2]) - 0.5
    down /= np.linalg.norm(down)
    day = rng.random()
    window = _vec3(np.clip(np.array(_color(rng, 0.6, (0.1, 1.0))) * (0.3 + 0.7 * day) + 60 * day, 0, 255))
    counts = {name: n * u(0.4, 1.6) for name, n in _CORE_FURNITURE}
    return SynthStyle(
        name=f"{RANDOM_PREFIX}{int(k)}",
        description=f"domain-randomised style {int(k)} (clseg_core.sim.synth_random.random_style)",
        wall=_finishes(rng, 3, _SURFACE, 0.45, neutral=0.5, v_range=(0.15, 1.0)),
        floor=_finishes(rng, 3, _FLOOR, 0.2, neutral=0.4, v_range=(0.1, 0.95)),
        ceiling=_finishes(rng, 2, ("noise", "tiles"), 0.7, neutral=0.7, v_range=(0.3, 1.0)),
        hard=_finishes(rng, 6, _HARD, 0.4, neutral=0.3),
        soft=_finishes(rng, 6, _SOFT, 0.3),
        accent=_finishes(rng, 8, _ALL, 0.6),
        appliance=_finishes(rng, 3, ("noise",), 0.8, neutral=0.6),
        window_view=window, window_brightness=u(0.5, 1.2), lamp_emission=u(0.6, 1.5),
        shape_weights=_vec3(rng.dirichlet([1.0, 1.0, 1.0])),
        color_jitter=u(0.03, 0.15),
        ambient=u(0.08, 0.6), light_direction=_vec3(down), light_intensity=u(0.05, 0.8),
        point_light_intensity=u(0.2, 1.4), point_light_falloff_m=u(1.4, 4.0), shadows=u(0.2, 0.9),
        light_tint=_vec3(tint),
        exposure=float(math.exp(rng.uniform(math.log(0.75), math.log(1.9)))), gamma=u(1.8, 2.4),
        vignetting=u(0.0, 0.45), blur_sigma=u(0.3, 1.0), color_noise_sigma=u(0.5, 8.0),
        depth_noise_scale=u(0.8, 1.6), depth_dropout=u(0.002, 0.02),
        furniture=_counts(**counts), curtain_prob=u(0.1, 0.9), blinds_prob=u(0.0, 0.5),
        pool_size=int(rng.integers(2, 6)), extra_lights=tuple(lights),
        jpeg_quality=int(rng.integers(40, 96)) if rng.random() < 0.7 else 0,
    )


def random2_style(k: int) -> SynthStyle:
    """``random_<k>`` with randomised floor plans (:data:`RANDOM2_LAYOUTS`) and glossy finishes
    (:data:`_GLOSSY_SHARE` of each palette, strength 0.1-0.7), drawn from a stream of their own so
    that every other knob is the same as ``random_<k>``'s."""
    base = random_style(k)
    rng = np.random.default_rng([int(k) & 0xFFFFFFFF, 0xD0A1, 0x6105])

    def glossy(pal: tuple[Finish, ...], share: float) -> tuple[Finish, ...]:
        return tuple(replace(f, gloss=float(rng.uniform(0.1, 0.7))) if rng.random() < share else f for f in pal)

    palettes: dict[str, Any] = {pal: glossy(getattr(base, pal), share) for pal, share in _GLOSSY_SHARE.items()}
    return replace(base, name=f"{RANDOM2_PREFIX}{int(k)}",
                   description=f"domain-randomised style {int(k)} with floor plans and gloss "
                               "(clseg_core.sim.synth_random.random2_style)",
                   layouts=RANDOM2_LAYOUTS, **palettes)


def night_style(k: int) -> SynthStyle:
    """``random_<k>``'s finishes and furniture mix at night (in a room of its own: room geometry is seeded
    by the style's name): weak ambient and directional light, one short-range
    point light with hard shadows, a night window, high gain and strong noise (the kind of light of the
    hand-made ``target_dark``, drawn at random from a stream of its own). For choosing the parameters of
    steps that read the colour image (the 2D refinements) on dark images that are not report rooms."""
    base = random_style(k)
    rng = np.random.default_rng([int(k) & 0xFFFFFFFF, 0xD0A1, 0x0417])
    u = lambda a, b: float(rng.uniform(a, b))  # noqa: E731
    return replace(base, name=f"{NIGHT_PREFIX}{int(k)}",
                   description=f"domain-randomised style {int(k)} at night (clseg_core.sim.synth_random.night_style)",
                   ambient=u(0.03, 0.1), light_intensity=u(0.02, 0.12), point_light_intensity=u(0.8, 1.4),
                   point_light_falloff_m=u(1.2, 2.2), shadows=u(0.6, 0.95), extra_lights=(),
                   window_view=_vec3(np.array(_color(rng, 0.3, (0.05, 0.25)))), window_brightness=u(0.6, 1.0),
                   lamp_emission=u(0.8, 1.4), exposure=u(0.45, 1.2), gamma=u(1.7, 2.1),
                   vignetting=u(0.2, 0.5), blur_sigma=u(0.5, 1.0), color_noise_sigma=u(5.0, 10.0))


#: Hand-made styles for *reporting only*: the pre-training bank never contains them and no
#: parameter is chosen on them. Each differs from the named sample styles in palette and light.
HOLDOUT_STYLES: dict[str, SynthStyle] = {
    "holdout_office": SynthStyle(
        name="holdout_office",
        description=("Open-plan office: light grey walls with a cobalt accent, blue-grey carpet tiles, "
                     "white ceiling tiles; grey laminate and aluminium furniture, charcoal fabrics; "
                     "cool fluorescent light, little shadow."),
        wall=(Finish((214, 216, 218)), Finish((40, 80, 170)), Finish((200, 204, 206), _tex("noise", 0.3, 0.05))),
        floor=(Finish((92, 102, 120), _tex("tiles", 0.5, 0.5, (70, 78, 92))),),
        ceiling=(Finish((238, 240, 240), _tex("tiles", 0.6, 0.6, (180, 182, 184))),),
        hard=(Finish((170, 172, 176)), Finish((210, 205, 195), _tex("wood", 0.008, 0.1)), Finish((120, 124, 130))),
        soft=(Finish((58, 60, 66), _tex("noise", 0.02, 0.15)), Finish((30, 70, 110), _tex("noise", 0.02, 0.12))),
        accent=(Finish((240, 240, 236)), Finish((220, 60, 40)), Finish((30, 160, 150)), Finish((250, 180, 30))),
        appliance=(Finish((236, 236, 236)), Finish((140, 144, 150))),
        window_view=(225, 235, 245), window_brightness=1.15, lamp_emission=1.3,
        shape_weights=(0.6, 0.4, 0.0), ambient=0.55, light_intensity=0.25, point_light_intensity=0.6,
        point_light_falloff_m=4.0, shadows=0.25, light_tint=(0.92, 1.0, 1.1), exposure=1.05, gamma=2.2,
        vignetting=0.1, blur_sigma=0.5, color_noise_sigma=2.5, jpeg_quality=75,
        furniture=_counts(desk=2.0, chair=1.5, bed=0.1, nightstand=0.2, whiteboard=1.0, bookshelf=1.0, sofa=0.4),
        extra_lights=((0.25, 0.25, 0.96, 0.4, 3.0, 0.95, 1.0, 1.08), (0.75, 0.75, 0.96, 0.4, 3.0, 0.95, 1.0, 1.08)),
    ),
    "holdout_loft": SynthStyle(
        name="holdout_loft",
        description=("Industrial loft: red-brown brick walls (tiles texture with mortar), polished grey "
                     "concrete floor, dark exposed ceiling; black steel and reclaimed wood furniture, "
                     "cognac leather and olive canvas; warm low sun from one side, strong shadows."),
        wall=(Finish((150, 72, 50), _tex("tiles", 0.22, 0.8, (200, 190, 175))), Finish((226, 222, 214))),
        floor=(Finish((140, 140, 136), _tex("noise", 0.5, 0.2)),),
        ceiling=(Finish((50, 50, 54)),),
        hard=(Finish((30, 30, 30)), Finish((130, 96, 66), _tex("wood", 0.012, 0.45)), Finish((90, 70, 52), _tex("wood", 0.01, 0.4))),
        soft=(Finish((150, 82, 40), _tex("noise", 0.05, 0.15)), Finish((96, 100, 60), _tex("noise", 0.03, 0.15))),
        accent=(Finish((210, 170, 60)), Finish((60, 90, 70)), Finish((200, 200, 190)), Finish((150, 40, 40))),
        appliance=(Finish((180, 180, 176)), Finish((30, 30, 30))),
        window_view=(255, 210, 150), window_brightness=1.2, lamp_emission=1.0,
        shape_weights=(0.4, 0.5, 0.1), ambient=0.25, light_direction=(0.8, 0.2, -0.55), light_intensity=0.85,
        point_light_intensity=0.4, point_light_falloff_m=2.5, shadows=0.8, light_tint=(1.15, 1.0, 0.8),
        exposure=1.1, gamma=2.1, vignetting=0.25, blur_sigma=0.6, color_noise_sigma=4.0,
        furniture=_counts(sofa=1.4, shelves=1.4, plant=1.5, kitchen=0.8),
    ),
    "holdout_nursery": SynthStyle(
        name="holdout_nursery",
        description=("Children's room: sunny yellow and sky-blue walls with polka-like checks, green "
                     "carpet, pale pink ceiling; white and primary-coloured plastic-like furniture, "
                     "patterned fabrics; bright even light, auto-exposure slightly high."),
        wall=(Finish((250, 220, 90)), Finish((130, 190, 240), _tex("checker", 0.12, 0.3, (240, 240, 250)))),
        floor=(Finish((80, 160, 80), _tex("noise", 0.04, 0.2)), Finish((230, 200, 160), _tex("planks", 0.012, 0.25))),
        ceiling=(Finish((250, 226, 230)),),
        hard=(Finish((246, 246, 246)), Finish((220, 50, 50)), Finish((40, 110, 210)), Finish((250, 200, 40))),
        soft=(Finish((240, 140, 180), _tex("stripes", 0.04, 0.5)), Finish((120, 200, 200), _tex("checker", 0.06, 0.4))),
        accent=(Finish((255, 120, 0)), Finish((150, 60, 200)), Finish((0, 180, 120)), Finish((255, 255, 255))),
        appliance=(Finish((245, 245, 245)), Finish((200, 200, 205))),
        window_view=(210, 235, 255), window_brightness=1.1, lamp_emission=1.0,
        shape_weights=(0.3, 0.2, 0.5), ambient=0.6, light_intensity=0.35, point_light_intensity=0.5,
        shadows=0.35, light_tint=(1.02, 1.0, 0.97), exposure=1.2, gamma=2.2, vignetting=0.15,
        blur_sigma=0.55, color_noise_sigma=3.0, jpeg_quality=60, pool_size=4,
        furniture=_counts(bed=1.2, box=3.0, floormat=1.5, desk=0.8, dining_table=0.2, kitchen=0.0,
                          refrigerator=0.0, television=0.2),
    ),
}
