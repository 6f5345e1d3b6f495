"""The procedural room generator and renderer (clseg_core.sim: styles, room_builder, trajectory, render,
synth) and the NYU40 label set."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from clseg_core.common.frames import SensorFrame
from clseg_core.common.nyu40 import CLASS_NAMES, NUM_CLASSES, PALETTE, class_id, colorize
from clseg_core.sim.render import make_K, render
from clseg_core.sim.room_builder import make_room
from clseg_core.sim.styles import STYLES, SynthStyle
from clseg_core.sim.synth import generate_scene
from clseg_core.sim.trajectory import trajectory

W, H = 80, 60


def _backproject(depth: np.ndarray, K: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points of the valid depth pixels, and their flat pixel indices."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    pc = np.stack([x, y, z, np.ones_like(z)], axis=0)
    return (T @ pc)[:3].T, v * depth.shape[1] + u


@pytest.fixture(scope="module")
def room_a():
    return make_room("source_a", 3)


@pytest.fixture(scope="module")
def traj_a(room_a):
    return trajectory(room_a, 300, 3)


# -- NYU40 -------------------------------------------------------------------------------------

def test_nyu40_names_palette_and_lookup():
    assert NUM_CLASSES == 41 == len(CLASS_NAMES) == len(PALETTE)
    assert CLASS_NAMES[0] == "unlabeled" and CLASS_NAMES[1] == "wall" and CLASS_NAMES[40] == "otherprop"
    assert class_id("refrigerator") == 24 and class_id("Shower Curtain") == 28 and class_id("lamp") == 35
    with pytest.raises(KeyError):
        class_id("spaceship")
    assert PALETTE.dtype == np.uint8 and PALETTE.shape == (41, 3)
    assert tuple(PALETTE[0]) == (0, 0, 0) and tuple(PALETTE[1]) == (174, 199, 232)
    assert len({tuple(c) for c in PALETTE}) == 41          # every class has its own colour
    lab = np.array([[0, 1], [5, 40]], dtype=np.uint8)
    img = colorize(lab)
    assert img.shape == (2, 2, 3) and img.dtype == np.uint8
    assert (img[1, 0] == PALETTE[5]).all() and (img[0, 0] == 0).all()


# -- camera, determinism -----------------------------------------------------------------------

def test_intrinsics_have_the_kinect_field_of_view():
    K = make_K(320, 240)
    assert K[0, 0] == K[1, 1] == pytest.approx(288.0)
    assert (K[0, 2], K[1, 2]) == (159.5, 119.5)
    hfov = np.degrees(2 * np.arctan(160 / K[0, 0]))
    assert 56 < hfov < 61


def test_same_seed_same_frames_other_seed_other_frames():
    a = list(generate_scene("source_b", 11, 4, W, H))
    b = list(generate_scene("source_b", 11, 4, W, H))
    c = list(generate_scene("source_b", 12, 4, W, H))
    for fa, fb in zip(a, b):
        assert fa.stamp_ns == fb.stamp_ns
        np.testing.assert_array_equal(fa.color, fb.color)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.labels, fb.labels)
        np.testing.assert_array_equal(fa.T_map_camera, fb.T_map_camera)
    assert not np.array_equal(a[0].color, c[0].color)
    assert not np.allclose(a[0].T_map_camera, c[0].T_map_camera)


def test_frames_have_the_sensorframe_layout():
    frames = list(generate_scene(STYLES["target_dark"], 2, 3, W, H, fps=15.0, start_ns=1_000))
    assert [f.stamp_ns for f in frames] == [1_000, 1_000 + 66_666_667, 1_000 + 133_333_333]
    for f in frames:
        assert isinstance(f, SensorFrame)
        assert f.color.shape == (H, W, 3) and f.color.dtype == np.uint8
        assert f.depth.shape == (H, W) and f.depth.dtype == np.float32
        assert f.labels.shape == (H, W) and f.labels.dtype == np.uint8
        assert f.K.dtype == np.float64 and f.T_map_camera.dtype == np.float64
        np.testing.assert_allclose(f.K, make_K(W, H))
        assert f.labels.max() <= 40


# -- styles ------------------------------------------------------------------------------------
FULL_STYLES = ("source_a", "source_b", "target_warm", "target_dark")


@pytest.fixture(scope="module")
def style_pixels():
    """Colour and label pixels of 8 frames from 2 rooms per style (the four full styles; the partial
    shifts share half of a source style on purpose)."""
    K = make_K(W, H)
    out = {}
    for name in FULL_STYLES:
        px, lab = [], []
        for seed in (0, 1):
            room = make_room(name, seed)
            rng = np.random.default_rng(seed)
            for T in trajectory(room, 240, seed)[::60]:
                c, _, l = render(room, name, K, T, W, H, rng)
                px.append(c.reshape(-1, 3))
                lab.append(l.ravel())
        out[name] = (np.concatenate(px).astype(np.float64), np.concatenate(lab))
    return out


def test_at_least_four_named_styles():
    assert set(FULL_STYLES) <= set(STYLES)
    for name, st in STYLES.items():
        assert isinstance(st, SynthStyle) and st.name == name and st.description


def test_partial_shifts_take_their_fields_from_two_styles():
    refurnished, night = STYLES["target_refurnished"], STYLES["target_night"]
    assert refurnished.wall == STYLES["source_a"].wall and refurnished.hard == STYLES["target_dark"].hard
    assert night.floor == STYLES["source_b"].floor and night.ambient == STYLES["target_dark"].ambient


def test_styles_have_clearly_different_colour_statistics(style_pixels):
    hists = {}
    for name, (px, _) in style_pixels.items():
        h = np.histogramdd(px // 32, bins=(8, 8, 8), range=((0, 8),) * 3)[0].ravel()
        hists[name] = h / h.sum()
    for a, b in itertools.combinations(hists, 2):
        overlap = np.minimum(hists[a], hists[b]).sum()
        assert overlap < 0.5, f"{a} and {b} share {overlap:.0%} of their colour histogram"
    lum = {n: px.mean() for n, (px, _) in style_pixels.items()}
    assert lum["target_dark"] < 0.5 * min(lum["source_a"], lum["source_b"])


def test_classes_are_not_separable_by_colour_alone(style_pixels):
    """A nearest-class-mean colour classifier, fitted on the very pixels it is tested on, stays
    far from perfect inside each style (shared palettes, textures, shading)."""
    for name, (px, lab) in style_pixels.items():
        cls = np.unique(lab)
        assert len(cls) >= 8
        means = np.array([px[lab == c].mean(0) for c in cls])
        pred = cls[np.argmin(((px[:, None, :] - means[None]) ** 2).sum(-1), axis=1)]
        balanced = np.mean([np.mean(pred[lab == c] == c) for c in cls])
        assert balanced < 0.7, f"{name}: colour alone separates classes ({balanced:.2f})"


# -- rooms and labels --------------------------------------------------------------------------

def test_rooms_contain_the_required_classes_without_overlaps():
    required = {"wall", "floor", "ceiling", "bed", "chair", "sofa", "table", "cabinet", "desk", "bookshelf",
                "door", "window", "picture", "lamp"}
    extras = {"dresser", "nightstand", "television", "curtain", "pillow", "box", "shelves", "counter", "sink",
              "refrigerator", "whiteboard", "books", "floormat"}
    seen: set[int] = set()
    for seed in range(4):
        room = make_room("source_a", seed)
        Wr, Dr, Hr = room.size
        assert 3.0 <= Wr <= 7.0 and 3.0 <= Dr <= 7.0 and 2.4 <= Hr <= 3.0
        assert len(room.triangle_labels) == len(room.triangles) == len(room.triangle_materials)
        assert room.triangle_materials.max() < len(room.materials)
        seen |= set(room.labels_present)
        objs = [o for o in room.objects if o.name != "floormat"]
        for o in objs:
            assert (o.lo >= -1e-6).all() and o.hi[0] <= Wr + 1e-6 and o.hi[1] <= Dr + 1e-6 and o.hi[2] <= Hr
        for a, b in itertools.combinations(objs, 2):
            inter = np.minimum(a.hi, b.hi) - np.maximum(a.lo, b.lo)
            assert (inter <= 1e-6).any(), f"{a.name} overlaps {b.name}"
    names = {CLASS_NAMES[i] for i in seen}
    assert required <= names, required - names
    assert len(extras & names) >= 6, extras & names


def test_many_classes_over_a_trajectory(room_a, traj_a):
    K = make_K(W, H)
    rng = np.random.default_rng(0)
    seen = np.zeros(NUM_CLASSES, dtype=np.int64)
    for T in traj_a[::10]:                      # 30 frames over 10 s
        _, _, lab = render(room_a, "source_a", K, T, W, H, rng)
        seen += np.bincount(lab.ravel(), minlength=NUM_CLASSES)
    nonzero = np.flatnonzero(seen[1:] >= 5) + 1
    assert len(nonzero) >= 8, [CLASS_NAMES[i] for i in nonzero]
    assert seen[0] == 0                          # a closed room: every ray hits a labelled surface
    assert seen[class_id("wall")] / seen.sum() < 0.7


def test_labels_are_exact_and_independent_of_sensor_noise(room_a, traj_a):
    K = make_K(W, H)
    T = traj_a[50]
    c1, d1, l1 = render(room_a, "target_dark", K, T, W, H, np.random.default_rng(1))
    c2, d2, l2 = render(room_a, "target_dark", K, T, W, H, np.random.default_rng(2))
    np.testing.assert_array_equal(l1, l2)
    assert not np.array_equal(c1, c2) and not np.array_equal(d1, d2)
    # the label of a pixel is the class of the triangle its ray hits
    sc = room_a.scene()
    import open3d as o3d
    Kinv = np.linalg.inv(K)
    v, u = np.mgrid[0:H, 0:W]
    dirs = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ Kinv.T @ T[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T[:3, 3], dirs.shape), dirs], 1).astype(np.float32)
    prim = sc.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy()
    np.testing.assert_array_equal(l1.ravel(), room_a.triangle_labels[prim])


# -- depth -------------------------------------------------------------------------------------

def test_depth_is_z_depth_on_the_surfaces(room_a, traj_a):
    """Back-projected depth pixels lie on the mesh within the noise model; floor pixels at z = 0."""
    K = make_K(W, H)
    rng = np.random.default_rng(5)
    sc = room_a.scene()
    floor_z = []
    for T in traj_a[::30]:
        _, depth, lab = render(room_a, "source_a", K, T, W, H, rng)
        pts, idx = _backproject(depth, K, T)
        dist = sc.compute_distance(pts.astype(np.float32)).numpy()
        z = depth.ravel()[idx]
        tol = 0.005 + 4 * (0.0012 + 0.0019 * (z - 0.4) ** 2)
        assert np.mean(dist < tol) > 0.98, np.percentile(dist, [50, 90, 99])
        floor = lab.ravel()[idx] == class_id("floor")
        floor_z.append(pts[floor, 2])
    fz = np.concatenate(floor_z)
    assert len(fz) > 300
    assert abs(np.median(fz)) < 0.01 and np.percentile(np.abs(fz), 95) < 0.05


def test_depth_holes_exist_but_are_a_minority(room_a, traj_a):
    K = make_K(W, H)
    rng = np.random.default_rng(7)
    fr = []
    for T in traj_a[::30]:
        _, depth, _ = render(room_a, "source_a", K, T, W, H, rng)
        assert np.isfinite(depth).all() and depth.min() >= 0
        valid = depth[depth > 0]
        assert valid.min() >= 0.29 and valid.max() <= 8.1
        fr.append(np.mean(depth == 0))
    fr = np.array(fr)
    assert fr.mean() > 0.002 and fr.max() < 0.2, fr


def test_depth_noise_grows_with_distance():
    """Noise of repeated renders of one pose: std(z) follows sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2."""
    room = make_room("source_b", 4)
    T = trajectory(room, 30, 4)[15]
    K = make_K(W, H)
    stack = np.stack([render(room, "source_b", K, T, W, H, np.random.default_rng(i))[1] for i in range(12)])
    ok = (stack > 0).all(0)
    mean, std = stack.mean(0)[ok], stack.std(0, ddof=1)[ok]
    near, far = mean < np.percentile(mean, 25), mean > np.percentile(mean, 75)
    assert np.median(std[far]) > np.median(std[near])
    pred = 0.0012 + 0.0019 * (mean - 0.4) ** 2
    ratio = np.median(std / pred)
    assert 0.6 < ratio < 1.4, ratio


# -- trajectory --------------------------------------------------------------------------------

def test_poses_are_rigid_and_upright(traj_a):
    for T in traj_a:
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
        assert R[2, 1] < -0.7             # camera y (down) points down in the map (z up)
        assert abs(R[2, 2]) < 0.75        # looking roughly horizontally (|pitch| < ~48 deg)
        assert 1.2 <= T[2, 3] <= 1.7


def test_trajectory_keeps_clearance_and_moves_like_a_handheld_camera():
    for style, seed in (("source_a", 3), ("target_warm", 8), ("target_dark", 1)):
        room = make_room(style, seed)
        poses = trajectory(room, 600, seed, fps=30.0)
        assert len(poses) == 600
        P = np.array([T[:3, 3] for T in poses])
        Wr, Dr, _ = room.size
        assert (P[:, 0] > 0.5).all() and (P[:, 0] < Wr - 0.5).all()
        assert (P[:, 1] > 0.5).all() and (P[:, 1] < Dr - 0.5).all()
        clearance = room.scene().compute_distance(P.astype(np.float32)).numpy()
        assert clearance.min() >= 0.5, clearance.min()
        step = np.linalg.norm(np.diff(P, axis=0), axis=1) * 30.0
        assert 0.3 <= step.mean() <= 0.5 and step.max() < 0.8, (step.mean(), step.max())
        Rs = np.array([T[:3, :3] for T in poses])
        cos = (np.einsum("nij,nij->n", Rs[:-1], Rs[1:]) - 1) / 2
        rate = np.degrees(np.arccos(np.clip(cos, -1, 1))) * 30.0
        assert 12 <= rate.mean() <= 45 and rate.max() < 120, (rate.mean(), rate.max())
        # smooth: accelerations stay small (no jumps)
        acc = np.linalg.norm(np.diff(P, 2, axis=0), axis=1) * 30.0 ** 2
        assert np.percentile(acc, 99) < 3.0
        # the camera looks around: the viewing direction covers a wide range of headings
        yaw = np.arctan2(Rs[:, 1, 2], Rs[:, 0, 2])
        assert np.ptp(np.unwrap(yaw)) > np.radians(120)


def test_trajectory_is_deterministic_and_prefix_consistent(room_a):
    a = trajectory(room_a, 50, 9)
    b = trajectory(room_a, 50, 9)
    longer = trajectory(room_a, 200, 9)
    for x, y, z in zip(a, b, longer):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_allclose(x, z, atol=1e-12)
    assert not np.allclose(a[10], trajectory(room_a, 50, 10)[10])


def test_the_clearance_grid_is_the_same_on_every_call():
    """The camera path follows the clearance grid; cv2.distanceTransform's SIMD path gave results 1-2 ulp
    apart from call to call, so two generations of the sample differed (poses by up to 7e-8 m)."""
    from clseg_core.sim.clearance import _clearance_grid
    room = make_room("source_a", 1)
    W, D, _H = room.size
    grids = [_clearance_grid(W, D, list(room.objects)) for _ in range(8)]
    assert all(g.tobytes() == grids[0].tobytes() for g in grids[1:])
    assert grids[0].dtype == np.float32 and grids[0].max() > 0.5
