"""Hindsight refinement of the semantic map: geometric segments and the gravity prior (clseg_core.mapping.segments, clseg_core.mapping.priors)."""
from __future__ import annotations

import numpy as np
import pytest

from clseg_core.mapping.priors import L_CEILING, L_FLOOR, L_WALL
from clseg_core.mapping.segments import RefineConfig, connected_components, refine, voxel_shares
from clseg_core.common.nyu40 import class_id
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.sim.synth import generate_scene

L_SOFA = class_id("sofa")


def test_connected_components_on_a_small_graph():
    # 0-1-2 chain, 3-4 pair, 5 alone; edges given in both directions and out of order
    lab = connected_components(6, np.array([2, 0, 4]), np.array([1, 1, 3]))
    assert lab.tolist() == [0, 0, 0, 3, 3, 5]
    assert connected_components(3, np.array([], np.int64), np.array([], np.int64)).tolist() == [0, 1, 2]
    # a long path needs many propagation rounds: pointer jumping must still finish it
    n = 5000
    perm = np.random.default_rng(0).permutation(n)
    lab = connected_components(n, perm[:-1], perm[1:])
    assert (lab == lab[0]).all()


@pytest.fixture(scope="module")
def room_frames():
    return list(generate_scene("source_a", 3, 40, 160, 120))


def _raycast_acc(smap, frames, table=None, mask_class=None):
    correct = total = 0
    for f in frames:
        res = smap.raycast(f.K, f.T_map_camera, f.width, f.height, table=table)
        m = f.labels > 0 if mask_class is None else f.labels == mask_class
        correct += int((res.labels[m] == f.labels[m]).sum())
        total += int(m.sum())
    return correct / max(total, 1)


def test_kimera_shares_are_the_vote_fractions():
    smap = SemanticMap(voxel_size=0.05)
    f = next(iter(generate_scene("source_a", 3, 1, 80, 60)))
    for i in range(10):
        smap.integrate(f, labels=np.full_like(f.labels, L_SOFA if i < 7 else L_WALL))
    sh, votes = voxel_shares(smap, smap.labeled_voxel_count, 4.0)
    assert np.allclose(sh.sum(1), 1.0)
    seen = sh[:, L_SOFA] > 0
    assert seen.mean() > 0.5
    # voxels seen by all ten views: 70 % sofa votes, 30 % wall votes
    full = sh[:, L_SOFA] + sh[:, L_WALL] > 0.99
    assert np.allclose(sh[full, L_SOFA], 0.7, atol=0.02)
    assert (votes[full] >= 10 - 1e-3).all() and (votes > 0).all()   # >= one vote per view


def test_ground_truth_survives_the_refinement(room_frames):
    smap = SemanticMap(voxel_size=0.05)
    for f in room_frames:
        smap.integrate(f, labels=f.labels)
    plain = _raycast_acc(smap, room_frames)
    r = refine(smap, RefineConfig(prior_strength=3.0, prior_wall=1.0))
    assert r is not None and r.segments > 10 and r.structural["floor"] >= 1 and r.structural["wall"] >= 1
    refined = _raycast_acc(smap, room_frames, r.table)
    assert plain > 0.9
    assert refined >= plain - 0.01                 # segments + prior do not undo correct labels


def test_prior_recovers_walls_the_network_calls_sofa(room_frames):
    """A network that calls 70 % of the wall / floor / ceiling pixels "sofa" (independently per view):
    voting keeps "sofa", the structural prior on the segments brings the structure back."""
    rng = np.random.default_rng(1)
    smap = SemanticMap(voxel_size=0.05)
    for f in room_frames:
        lab = f.labels.copy()
        structure = np.isin(lab, [L_WALL, L_FLOOR, L_CEILING])
        lab[structure & (rng.random(lab.shape) < 0.7)] = L_SOFA
        smap.integrate(f, labels=lab)
    walls_plain = _raycast_acc(smap, room_frames, mask_class=L_WALL)
    floor_plain = _raycast_acc(smap, room_frames, mask_class=L_FLOOR)
    assert walls_plain < 0.2 and floor_plain < 0.2          # the majority of the votes is wrong
    no_prior = refine(smap, RefineConfig(prior_strength=0.0))
    assert _raycast_acc(smap, room_frames, no_prior.table, mask_class=L_WALL) < 0.2   # pooling alone: no
    r = refine(smap, RefineConfig(prior_strength=3.0, prior_wall=1.0))
    assert _raycast_acc(smap, room_frames, r.table, mask_class=L_WALL) > 0.7
    assert _raycast_acc(smap, room_frames, r.table, mask_class=L_FLOOR) > 0.8
    default = refine(smap, RefineConfig())          # floor and ceiling only: the walls stay as voted
    assert _raycast_acc(smap, room_frames, default.table, mask_class=L_FLOOR) > 0.8
    assert _raycast_acc(smap, room_frames, default.table, mask_class=L_WALL) < 0.2
    # objects that were labelled right stay right
    objects = [f for f in room_frames]
    acc_obj_plain = _objects_acc(smap, objects, None)
    assert _objects_acc(smap, objects, r.table) >= acc_obj_plain - 0.05


def test_prior_reaches_only_the_points_of_a_segment_that_fit_its_structure():
    """A floor segment that grew up a chair leg (region growing round a smoothly rounded corner) is
    a floor, but its points 0.15-0.4 m up are not: the prior is for the floor's points."""
    from clseg_core.mapping.priors import structural_prior
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(0, 3, (2000, 2)), np.zeros(2000)]
    leg = np.c_[np.full(200, 1.0), rng.uniform(0, 0.05, 200), np.linspace(0.15, 0.4, 200)]
    pts = np.vstack([floor, leg]).astype(np.float32)
    nrm = np.vstack([np.tile([0, 0, 1.0], (2000, 1)), np.tile([1.0, 0, 0], (200, 1))]).astype(np.float32)
    seg = np.zeros(len(pts), np.int64)                    # one segment: the floor and the leg
    found: dict[str, int] = {}
    prior, fits = structural_prior(pts, nrm, seg, np.array([len(pts)]), 0.05, RefineConfig(), found)
    assert found["floor"] == 1 and prior[0, L_FLOOR] == 1.0
    assert fits[:2000].all() and not fits[2000:].any()


def _objects_acc(smap, frames, table):
    correct = total = 0
    for f in frames:
        res = smap.raycast(f.K, f.T_map_camera, f.width, f.height, table=table)
        m = (f.labels > 0) & ~np.isin(f.labels, [L_WALL, L_FLOOR, L_CEILING])
        correct += int((res.labels[m] == f.labels[m]).sum())
        total += int(m.sum())
    return correct / max(total, 1)


def test_refine_on_an_empty_map_and_bad_config():
    assert refine(SemanticMap(voxel_size=0.05)) is None
    with pytest.raises(ValueError, match="segment_weight"):
        RefineConfig(segment_weight=1.5)
    with pytest.raises(ValueError, match="up"):
        RefineConfig(up=(0.0, 0.0, 0.0))


def test_raycast_refuses_a_table_of_another_map_state(room_frames):
    smap = SemanticMap(voxel_size=0.05)
    smap.integrate(room_frames[0], labels=room_frames[0].labels)
    f = room_frames[0]
    bad = (np.zeros((3, 5), np.uint8), np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match="another state"):
        smap.raycast(f.K, f.T_map_camera, f.width, f.height, table=bad)
    res = smap.raycast(f.K, f.T_map_camera, f.width, f.height)
    assert res.columns is not None and res.columns.shape == f.labels.shape


def test_2d_refinements_follow_the_image():
    """SLIC, flow and CRF each turn noisy evidence on a two-region image into the regions' labels,
    keep pixels without evidence unlabeled, and return a normalised top-k."""
    import numpy as np
    from clseg_core.mapping import refine_2d
    from clseg_core.common.nyu40 import NUM_CLASSES
    rng = np.random.default_rng(0)
    h, w = 60, 80
    color = np.zeros((h, w, 3), np.uint8)
    color[:, : w // 2] = (200, 40, 40)
    color[:, w // 2:] = (40, 40, 200)
    truth = np.where(np.arange(w)[None, :] < w // 2, 1, 5).repeat(h, 0).astype(np.uint8)
    wrong = rng.random((h, w)) < 0.25  # 25 % of the pixels say class 7 first, the true class second
    ids = np.zeros((3, h, w), np.uint8)
    probs = np.zeros((3, h, w), np.float32)
    ids[0], probs[0] = np.where(wrong, 7, truth), np.where(wrong, 0.45, 0.6)
    ids[1], probs[1] = np.where(wrong, truth, 7), np.where(wrong, 0.35, 0.2)
    ids[:, :5, :5], probs[:, :5, :5] = 0, 0.0  # no evidence here (a ray that hit nothing)
    methods = ["slic", "flow"] + (["crf"] if refine_2d.crf_available() else [])
    for m in methods:
        prev = (color, ids, probs) if m == "flow" else None
        out_ids, out_probs = refine_2d.refine(m, color, ids, probs, NUM_CLASSES, previous=prev)
        lab = out_ids[0]
        has = probs[0] > 0
        assert (lab[~has] == 0).all(), m
        if m != "flow":  # flow with the same frame twice only doubles the evidence: no smoothing
            assert (lab[has] == truth[has]).mean() > 0.95, (m, (lab[has] == truth[has]).mean())
        assert np.all(out_probs.sum(axis=0)[has] <= 1.0 + 1e-5) and np.all(out_probs[0][has] > 0), m


def test_2d_refinement_chain_applies_each_method_to_the_result_of_the_one_before():
    """refine_2d.apply('slic+crf') is SLIC, then the CRF on SLIC's output; it keeps each method's input
    of the frame before for the next call (flow's partner)."""
    import numpy as np
    from clseg_core.mapping import refine_2d
    from clseg_core.common.nyu40 import NUM_CLASSES
    if not refine_2d.crf_available():
        pytest.skip("pydensecrf2 is not installed")
    rng = np.random.default_rng(1)
    h, w = 40, 50
    color = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    ids = rng.integers(1, 6, (3, h, w)).astype(np.uint8)
    probs = np.sort(rng.random((3, h, w)).astype(np.float32), axis=0)[::-1] / 2
    memory: dict = {}
    got = refine_2d.apply("slic+crf", color, ids, probs, NUM_CLASSES, memory)
    step = refine_2d.refine("slic", color, ids, probs, NUM_CLASSES)
    want = refine_2d.refine("crf", color, *step, NUM_CLASSES)
    assert np.array_equal(got[0], want[0]) and np.allclose(got[1], want[1])
    assert set(memory) == {"slic", "crf"} and memory["slic"][1] is ids and np.array_equal(memory["crf"][1], step[0])
    with pytest.raises(ValueError, match="unknown 2D refinement 'blur'"):
        refine_2d.apply("slic+blur", color, ids, probs, NUM_CLASSES, {})


def test_dense_crf_keeps_the_evidence_as_confidence():
    """The CRF relabels; the confidence of each class it ranks is the input's probability of that class
    (not its near-1 marginal), so that a downstream confidence threshold keeps its meaning."""
    import numpy as np
    from clseg_core.mapping import refine_2d
    from clseg_core.common.nyu40 import NUM_CLASSES
    if not refine_2d.crf_available():
        pytest.skip("pydensecrf2 is not installed")
    h, w = 60, 80
    color = np.zeros((h, w, 3), np.uint8)
    color[:, : w // 2] = (200, 40, 40)
    color[:, w // 2:] = (40, 40, 200)
    ids = np.zeros((3, h, w), np.uint8)
    probs = np.zeros((3, h, w), np.float32)
    ids[0] = np.where(np.arange(w)[None, :] < w // 2, 1, 5)
    probs[0], ids[1], probs[1] = 0.55, 7, 0.35
    ids[0, 20:24, 10:14], ids[1, 20:24, 10:14] = 7, 1       # a patch that says 7 first, the region's 1 second
    probs[0, 20:24, 10:14], probs[1, 20:24, 10:14] = 0.45, 0.4
    out_ids, out_probs = refine_2d.dense_crf(color, ids, probs, NUM_CLASSES)
    assert (out_ids[0, 20:24, 10:14] == 1).all()                 # the region's class wins the patch back
    assert np.allclose(out_probs[0, 20:24, 10:14], 0.4)          # with the evidence the patch had for it
    assert np.allclose(out_probs[0, 40:, 50:], 0.55) and (out_ids[0, 40:, 50:] == 5).all()
    marg_ids, marg = refine_2d.dense_crf(color, ids, probs, NUM_CLASSES,
                                         refine_2d.Refine2dConfig(crf_evidence_confidence=False))
    assert np.array_equal(marg_ids[0], out_ids[0]) and marg[0].mean() > 0.9


def test_slic_keeps_its_superpixels_on_a_dark_noisy_image():
    """A dark image with sensor noise (a room at night): SLIC on the raw pixels breaks into specks that
    its connectivity step merges into a single superpixel, so the vote labels the whole image with one
    class. With the default pre-smoothing the four regions keep their own labels."""
    import numpy as np
    from clseg_core.mapping import refine_2d
    from clseg_core.common.nyu40 import NUM_CLASSES
    rng = np.random.default_rng(0)
    h, w = 120, 160
    base = np.zeros((h, w, 3), np.float32)
    truth = np.zeros((h, w), np.uint8)
    for (r, c), colour, cls in zip([(0, 0), (0, 1), (1, 0), (1, 1)],
                                   [(40, 30, 28), (28, 34, 44), (20, 22, 20), (48, 40, 30)], [1, 2, 3, 5]):
        base[r * h // 2:(r + 1) * h // 2, c * w // 2:(c + 1) * w // 2] = colour
        truth[r * h // 2:(r + 1) * h // 2, c * w // 2:(c + 1) * w // 2] = cls
    color = np.clip(base + rng.normal(0, 8, base.shape), 0, 255).astype(np.uint8)
    ids = np.zeros((3, h, w), np.uint8)
    probs = np.zeros((3, h, w), np.float32)
    ids[0], probs[0] = truth, 0.6
    out_ids, _ = refine_2d.slic_vote(color, ids, probs, NUM_CLASSES)
    assert (out_ids[0] == truth).mean() > 0.9
    assert len(np.unique(out_ids[0])) == 4
