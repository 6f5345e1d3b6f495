"""Domain-randomised styles (clseg_core.sim.synth_random) and the pre-training bank (clseg_core.sim.pretrain_bank)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from clseg_core.common.nyu40 import class_id
from clseg_core.io.bag_io import SPLIT_TEST, SPLIT_TRAIN, read_frames
from clseg_core.sim.pretrain_bank import REPORT_SETS, RoomSpec, bank_bags, bank_rooms, ensure_bank, strided_frames
from clseg_core.sim.render import make_K, render
from clseg_core.sim.room_builder import make_room
from clseg_core.sim.styles import STYLES, get_style
from clseg_core.sim.synth_random import HOLDOUT_STYLES, color_temperature_rgb, night_style, random2_style, random_style
from clseg_core.sim.trajectory import trajectory
from clseg_core.sim.version import GENERATOR_VERSION


def test_random_styles_are_deterministic_and_differ():
    a, b = random_style(3), random_style(3)
    assert a == b
    others = [random_style(k) for k in range(8)]
    walls = {s.wall[0].color for s in others}
    assert len(walls) == 8                              # every style draws its own colours
    assert len({s.light_tint for s in others}) == 8
    assert {s.pool_size for s in others} <= set(range(2, 6))


def test_random_styles_cover_the_gamut_and_the_knobs():
    styles = [random_style(k) for k in range(60)]
    hues = []
    import colorsys
    for s in styles:
        for f in s.hard + s.soft + s.accent:
            r, g, b = (c / 255.0 for c in f.color)
            h, sat, v = colorsys.rgb_to_hsv(r, g, b)
            if sat > 0.3:
                hues.append(h)
    counts, _ = np.histogram(hues, bins=12, range=(0, 1))
    assert counts.min() > 0.3 * counts.mean()           # every twelfth of the hue circle is drawn
    kinds = {f.texture.kind for s in styles for f in s.wall + s.floor + s.hard + s.soft + s.accent}
    assert kinds == {"plain", "stripes", "checker", "noise", "wood", "planks", "tiles"}
    assert any(s.extra_lights for s in styles) and any(not s.extra_lights for s in styles)
    assert any(s.jpeg_quality for s in styles) and any(s.jpeg_quality == 0 for s in styles)
    exposures = [s.exposure for s in styles]
    assert min(exposures) < 0.9 and max(exposures) > 1.6


def test_get_style_resolves_random_and_holdout_names():
    assert get_style("random_12") == random_style(12)
    assert get_style("holdout_loft") is HOLDOUT_STYLES["holdout_loft"]
    assert get_style("source_a") is STYLES["source_a"]
    with pytest.raises(KeyError, match="random_<k>"):
        get_style("random_x")
    assert not set(HOLDOUT_STYLES) & set(STYLES)


def test_night_styles_are_their_random_rooms_in_the_dark():
    """night_<k>: random_<k>'s finishes and furniture mix, only light and camera redrawn; its frames
    are much darker (the room itself is its own: geometry is seeded by the style's name)."""
    light_and_camera = {"ambient", "light_intensity", "point_light_intensity", "point_light_falloff_m", "shadows",
                        "extra_lights", "window_view", "window_brightness", "lamp_emission", "exposure", "gamma",
                        "vignetting", "blur_sigma", "color_noise_sigma", "name", "description"}
    day, night = random_style(7), night_style(7)
    assert get_style("night_7") == night
    changed = {f for f in day.__dataclass_fields__ if getattr(day, f) != getattr(night, f)}
    assert changed <= light_and_camera and "ambient" in changed
    spec_day, spec_night = RoomSpec("random_7", 1007, 2), RoomSpec("night_7", 1007, 2)
    day_frames, night_frames = list(strided_frames(spec_day, 64, 48)), list(strided_frames(spec_night, 64, 48))
    assert np.mean([f.color.mean() for f in night_frames]) < 0.7 * np.mean([f.color.mean() for f in day_frames])


def test_colour_temperature_is_warm_to_cool():
    warm, cool = color_temperature_rgb(2500), color_temperature_rgb(8000)
    assert warm[0] > warm[2] and cool[2] > cool[0]
    assert np.isclose(np.mean(warm), 1.0) and np.isclose(np.mean(cool), 1.0)


def test_extra_lights_and_jpeg_change_only_the_colour():
    room = make_room("source_a", 5)
    T = trajectory(room, 1, 5)[0]
    K = make_K(80, 60)
    base = STYLES["source_a"]
    lit = replace(base, extra_lights=((0.5, 0.5, 0.9, 0.8, 3.0, 1.2, 1.0, 0.8),))
    c0, d0, l0 = render(room, base, K, T, 80, 60, np.random.default_rng(0))
    c1, d1, l1 = render(room, lit, K, T, 80, 60, np.random.default_rng(0))
    assert np.array_equal(l0, l1) and np.array_equal(d0, d1)
    assert c1.astype(int).sum() > c0.astype(int).sum()  # more light, brighter
    cj, dj, lj = render(room, replace(base, jpeg_quality=30), K, T, 80, 60, np.random.default_rng(0))
    assert np.array_equal(l0, lj) and cj.shape == c0.shape and cj.dtype == np.uint8
    assert 0 < np.abs(cj.astype(int) - c0.astype(int)).mean() < 20


def test_strided_frames_follow_the_trajectory():
    spec = RoomSpec("random_1", 1001, 3)
    frames = list(strided_frames(spec, 64, 48, stride=10))
    room = make_room(get_style("random_1"), 1001)
    poses = trajectory(room, 30, 1001)
    assert len(frames) == 3
    for i, f in enumerate(frames):
        assert np.allclose(f.T_map_camera, poses[10 * i])
        assert f.labels is not None and (f.labels > 0).mean() > 0.9
    assert frames[1].stamp_ns - frames[0].stamp_ns == pytest.approx(1e9 / 3, abs=1)


def test_bank_recipe_has_per_room_split_and_report_sets_stay_out():
    rooms = bank_rooms(20, 5)
    assert [r.style for r in rooms] == [f"random_{k}" for k in range(20)]
    bank_seeds = {r.seed for r in rooms}
    bank_styles = {r.style for r in bank_rooms(100000, 1)}
    for name, specs in REPORT_SETS.items():
        assert all(s.seed not in bank_seeds and s.style not in bank_styles for s in specs)
        if name not in ("tune", "tune_night"):
            assert all(not s.style.startswith(("random_", "night_")) for s in specs)
    assert {s.style for s in REPORT_SETS["holdout"]} == set(HOLDOUT_STYLES)


def test_ensure_bank_writes_whole_rooms_per_split(tmp_path, monkeypatch):
    import clseg_core.sim.pretrain_bank as pb
    monkeypatch.setattr(pb, "SIZE", (64, 48))
    bags = ensure_bank(tmp_path / "bank", rooms=3, frames=2, val_rooms=1, workers=1, log=lambda m: None)
    assert [b.name for b in bags] == ["train_0", "val"]
    assert bank_bags(tmp_path / "bank") == bags
    train = list(read_frames(bags[0]))
    val = list(read_frames(bags[1]))
    assert len(train) == 4 and {f.split for f in train} == {SPLIT_TRAIN}
    assert len(val) == 2 and {f.split for f in val} == {SPLIT_TEST}
    mtime = bags[0].stat().st_mtime_ns
    assert ensure_bank(tmp_path / "bank", rooms=3, frames=2, val_rooms=1, workers=1, log=lambda m: None) == bags
    assert bags[0].stat().st_mtime_ns == mtime         # the stamp matches: nothing regenerated
    with pytest.raises(ValueError, match="val_rooms"):
        ensure_bank(tmp_path / "b2", rooms=3, frames=2, val_rooms=3)


def test_sets_made_by_an_older_generator_are_made_again(tmp_path, monkeypatch):
    import clseg_core.sim.pretrain_bank as pb
    monkeypatch.setattr(pb, "SIZE", (64, 48))
    sets = {"a": [RoomSpec("source_a", 1, 2)], "b": [RoomSpec("source_b", 3, 2)]}
    said: list[str] = []
    bags = pb._ensure_sets(tmp_path, sets, False, said.append)
    assert (tmp_path / "GENERATOR").read_text() == f"a generator {GENERATOR_VERSION}\nb generator {GENERATOR_VERSION}\n"
    assert len(list(read_frames(bags["a"]))) == 2
    mtimes = {n: (b / "metadata.yaml").stat().st_mtime_ns for n, b in bags.items()}
    assert pb._ensure_sets(tmp_path, sets, False, said.append) == bags          # current: nothing made again
    assert {n: (b / "metadata.yaml").stat().st_mtime_ns for n, b in bags.items()} == mtimes
    # a bag of an older generator (no line, as every set made before the stamp existed) is replaced
    (tmp_path / "GENERATOR").write_text(f"b generator {GENERATOR_VERSION}\n")
    (bags["a"] / "stale").write_text("")
    said.clear()
    pb._ensure_sets(tmp_path, sets, False, said.append)
    assert not (bags["a"] / "stale").exists() and len(list(read_frames(bags["a"]))) == 2
    assert (bags["b"] / "metadata.yaml").stat().st_mtime_ns == mtimes["b"]
    assert any("older room generator" in m and str(bags["a"]) in m for m in said), said


def test_missing_bank_says_how_to_make_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="--pretrain-bank"):
        bank_bags(tmp_path / "nothing")
    from clseg_tools.train_cli import main
    assert main(["--bank", str(tmp_path / "nothing"), "--out", str(tmp_path / "run")]) == 1


@pytest.mark.parametrize("layout", ["l_shape", "two_rooms", "sloped"])
def test_floor_plans_keep_the_camera_clear_and_label_their_walls(layout):
    room = make_room(f"holdout_office@{layout}", 11)
    assert room.layout == layout
    names = {ob.name for ob in room.objects}
    wall = room.triangle_labels == class_id("wall")
    if layout == "l_shape":
        assert "wall_block" in names
    elif layout == "two_rooms":
        assert {"partition", "partition_header", "door_frame"} <= names
    else:
        ceiling = room.triangles[room.triangle_labels == class_id("ceiling")].ravel()
        z = room.vertices[ceiling, 2]
        assert np.ptp(z) > 0.6, "the ceiling slab should rise by 0.4-1.2 m (plus its thickness)"
    assert wall.any()
    poses = trajectory(room, 300, 11)
    P = np.array([T[:3, 3] for T in poses], dtype=np.float32)
    clearance = room.scene().compute_distance(P).numpy()
    assert clearance.min() >= 0.5, clearance.min()       # the new walls count as surfaces too
    # furniture never overlaps the layout's walls
    blocks = [ob for ob in room.objects if ob.name in ("wall_block", "partition")]
    for ob in room.objects:
        if ob.on_wall:
            continue
        for b in blocks:
            assert not (np.all(ob.lo < b.hi - 1e-3) and np.all(ob.hi > b.lo + 1e-3)), (ob.name, b.name)


def test_styles_without_layouts_draw_the_rooms_they_drew_before():
    st = get_style("holdout_loft")
    a, b = make_room(st, 5), make_room(replace(st, layouts=()), 5)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    boxed = make_room(replace(st, layouts=(("box", 1.0),)), 5)   # drawn, but box: same geometry
    np.testing.assert_array_equal(a.vertices, boxed.vertices)
    with pytest.raises(ValueError, match="unknown layouts"):
        make_room(replace(st, layouts=(("dome", 1.0),)), 5)


def test_gloss_adds_highlights_and_changes_nothing_else():
    st = get_style("source_a")
    glossy = replace(st, name="source_a", **{p: tuple(replace(f, gloss=0.6) for f in getattr(st, p))
                                            for p in ("wall", "floor", "hard", "appliance")})
    matte_room, glossy_room = make_room(st, 3), make_room(glossy, 3)
    T = trajectory(matte_room, 30, 3)[20]
    K = make_K(160, 120)
    c0, d0, l0 = render(matte_room, st, K, T, 160, 120, np.random.default_rng(1))
    c1, d1, l1 = render(glossy_room, glossy, K, T, 160, 120, np.random.default_rng(1))
    np.testing.assert_array_equal(l0, l1)
    np.testing.assert_array_equal(d0, d1)
    diff = c1.astype(int) - c0.astype(int)
    assert diff.min() >= -2                          # a highlight only adds light (noise: +-1)
    assert (diff.max(axis=2) > 10).mean() > 0.01     # and it is visible somewhere


def test_random2_is_random_with_floor_plans_and_gloss():
    a, b = random_style(3), random2_style(3)
    assert get_style("random2_3") == b and b.name == "random2_3" and b.layouts
    assert (a.exposure, a.light_tint, a.furniture) == (b.exposure, b.light_tint, b.furniture)
    assert [f.color for f in a.hard] == [f.color for f in b.hard]
    assert any(f.gloss > 0 for pal in (b.hard, b.floor, b.appliance) for f in pal)
    assert all(f.gloss == 0 for pal in (a.hard, a.floor, a.appliance) for f in pal)
    layouts = {make_room(f"random2_{k}", 1000 + k).layout for k in range(16)}
    assert layouts == {"box", "l_shape", "two_rooms", "sloped"}
