"""The hindsight pass (clseg_core.mapping.hindsight): from a copy of the final map it gives, bit for
bit, the labels the map itself gives, the same in the worker process as in the caller's thread, and a
failed pass costs only its own labels."""
from __future__ import annotations

import numpy as np
import pytest

from clseg_core.mapping.hindsight import (HindsightJob, HindsightPass, HindsightView, HindsightWorker, depth_from_mm,
                                          depth_to_mm)
from clseg_core.mapping.segments import RefineConfig, refine
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label
from clseg_core.common.nyu40 import class_id
from clseg_core.sim.synth import generate_scene


@pytest.fixture(scope="module")
def noisy_room():
    """A map fused from ground truth with a sofa patch in every frame (so segments and CRF have work)."""
    frames = list(generate_scene("source_a", 5, 24, 160, 120))
    smap = SemanticMap(voxel_size=0.05)
    rng = np.random.default_rng(0)
    for f in frames:
        labels = f.labels.copy()
        y, x = rng.integers(0, 80), rng.integers(0, 120)
        labels[y:y + 40, x:x + 40] = class_id("sofa")
        smap.integrate(f, labels=labels)
    views = [HindsightView(f.K, f.T_map_camera, f.width, f.height,
                           depth_to_mm(f.depth_m()), f.color)
             for f in frames[::3]]
    return smap, views


def _job(smap, views, task_id=7):
    return HindsightJob.of(task_id, smap, views, refine=True, refine_config=RefineConfig(), refine_2d_spec="crf")


def test_the_copy_gives_the_maps_own_labels(noisy_room):
    smap, views = noisy_room
    hp = HindsightPass(_job(smap, views))
    assert hp.task_id == 7 and hp.map.version == smap.version and "segments over" in hp.detail
    refined = refine(smap, RefineConfig())
    memory: dict = {}
    for v in views:
        got = hp.label(v)
        res, ids, probs = view_label(smap, v.K, v.T, v.width, v.height, table=refined.table, color=v.color,
                                     refine_2d_spec="crf", memory=memory, depth=depth_from_mm(v.depth_mm))
        # bit for bit: the copy carries the class table's values as stored (export_blocks(as_stored=True))
        assert np.array_equal(got.ids, ids) and np.array_equal(got.probs, probs)
        assert np.array_equal(got.segment_conf, refined.segment_conf[res.columns])
        assert (got.ids[0] > 0).mean() > 0.5 and got.seconds > 0


def test_the_worker_gives_the_same_labels_and_survives_a_failed_pass(noisy_room):
    smap, views = noisy_room
    here_pass = HindsightPass(_job(smap, views))
    here, here_detail = [here_pass.label(v) for v in views], here_pass.detail
    bad_view = HindsightView(views[0].K, views[0].T, views[0].width, views[0].height,
                             np.zeros((7, 7), np.uint16), None)
    worker = HindsightWorker(nice=0)
    try:
        assert worker.ready.result(timeout=120) > 0
        first = worker.submit(_job(smap, views, 1))
        failed = worker.submit(_job(smap, [views[0], bad_view], 2))
        again = worker.submit(_job(smap, views[:2], 3))
        version, detail = first.started.result(timeout=300)
        assert version == smap.version and detail.rsplit(",", 1)[0] == here_detail.rsplit(",", 1)[0]  # but the ms
        there = [f.result(timeout=300) for f in first.labels]
        failed.labels[0].result(timeout=300)
        with pytest.raises(ValueError, match="depth"):
            failed.labels[1].result(timeout=300)
        again_labels = [f.result(timeout=300) for f in again.labels]    # the worker goes on after it
    finally:
        worker.close()
    for a, b in zip(here, there):
        assert np.array_equal(a.ids, b.ids) and np.array_equal(a.probs, b.probs)
        assert np.array_equal(a.segment_conf, b.segment_conf)
    assert np.array_equal(again_labels[1].ids, here[1].ids)


def test_an_empty_map_labels_nothing():
    smap = SemanticMap(voxel_size=0.05)
    f = next(iter(generate_scene("source_a", 5, 1, 80, 60)))
    hp = HindsightPass(HindsightJob.of(0, smap, []))
    label = hp.label(HindsightView(f.K, f.T_map_camera, f.width, f.height))
    assert hp.detail == "" and (label.ids == 0).all() and label.segment_conf is None


def test_the_worker_gives_a_pass_memory_back():
    """A pass's map copy, refinement and CRF scratch are freed and handed back to the kernel at its end:
    the idle worker stays near its warmed-up size instead of its peak (measured with the sample's room:
    948 MB after a pass without the release, 645 with it, 633 warmed up)."""
    import psutil
    frames = list(generate_scene("source_a", 5, 30, 320, 240))
    smap = SemanticMap(voxel_size=0.05)
    for f in frames:
        smap.integrate(f, labels=f.labels)
    views = [HindsightView(f.K, f.T_map_camera, f.width, f.height, depth_to_mm(f.depth_m()), f.color) for f in frames]
    worker = HindsightWorker(nice=0)
    try:
        proc = psutil.Process(worker.ready.result(timeout=120))
        before = proc.memory_info().rss
        running = worker.submit(_job(smap, views))
        peak = before
        for fut in running.labels:
            fut.result(timeout=120)
            peak = max(peak, proc.memory_info().rss)
        running.ended.result(timeout=60)
        after = proc.memory_info().rss
    finally:
        worker.close()
    assert peak - before > 50e6, (before, peak)   # the pass needs memory of its own
    assert after - before < 0.3 * (peak - before), (before / 1e6, peak / 1e6, after / 1e6)
