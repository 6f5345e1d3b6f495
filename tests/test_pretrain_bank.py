"""Domain-randomised styles (clseg_core.synth_random) and the pre-training bank (clseg_core.pretrain_bank)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from clseg_core.bag_io import SPLIT_TEST, SPLIT_TRAIN, read_frames
from clseg_core.pretrain_bank import REPORT_SETS, RoomSpec, bank_bags, bank_rooms, ensure_bank, strided_frames
from clseg_core.synth import STYLES, get_style, make_K, make_room, render, trajectory
from clseg_core.synth_random import HOLDOUT_STYLES, color_temperature_rgb, random_style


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
        if name != "tune":
            assert all(not s.style.startswith("random_") for s in specs)
    assert {s.style for s in REPORT_SETS["holdout"]} == set(HOLDOUT_STYLES)


def test_ensure_bank_writes_whole_rooms_per_split(tmp_path, monkeypatch):
    import clseg_core.pretrain_bank as pb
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


def test_missing_bank_says_how_to_make_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="--pretrain-bank"):
        bank_bags(tmp_path / "nothing")
    from clseg_tools.train_cli import main
    assert main(["--bank", str(tmp_path / "nothing"), "--out", str(tmp_path / "run")]) == 1
