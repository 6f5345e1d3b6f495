"""Mapper and pseudo-label nodes over DDS (player -> pose_intake -> mapper -> pseudo_labels ->
recorder, lockstep). Ground-truth labels fused into the map and ray-cast back reach high accuracy
(the thesis' pipeline check); the pseudo-label node's replica, fed only by block updates, gives the
same labels as the mapper's own map saved through ~/save_map (with zstd-compressed updates); online
labels read at the measured points without the ray cast (online_raycast false) are as good."""
from __future__ import annotations

import pytest
import yaml

from clseg_core.common.run_events import ENV as EVENTS_ENV
from clseg_core.common.run_events import read_events
from clseg_core.io import converters as cv
from clseg_core.io.bag_io import image_array, open_reader, read_frames, stamp_of, typestore
from clseg_core.sim.sample import SceneSpec, synth_scenes
from clseg_core.mapping.segments import RefineConfig, refine
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label
from clseg_msgs.srv import SaveMap
from clseg_nodes.params.pseudo_labels import PARAMS
from ros_helpers import CAMERA_REMAPS, ROOT, SpinningNode, launched, wait_for


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mapgraph")
    bag = cv.write_scenes(tmp / "src", synth_scenes([SceneSpec("source_a", 21, 40, 1)], 160, 120), log=lambda m: None)
    out = tmp / "out"
    mp = str(ROOT / "params" / "mapper.yaml")
    nodes = [
        {"name": "recorder", "executable": "recorder", "required": False,
         "parameters": {"output": str(out), "topics": ["/pseudo_labels"], "discovery_period": 0.2}},
        {"name": "pose_intake", "executable": "pose_intake", "remappings": CAMERA_REMAPS,
         "parameters": {"with_prediction": False, "with_ground_truth": True, "with_frame_meta": True}},
        # zstd-compressed updates (a replica on another machine's setting): the replica test below then
        # also shows that the compressed path over DDS gives the mapper's own map
        {"name": "mapper", "executable": "mapper", "params": [mp], "env": {EVENTS_ENV: str(tmp / "events.jsonl")},
         "parameters": {"use_ground_truth": True, "update_compression": "zstd"}},
        # online labels read at the measured points only (online_raycast false, the live graphs' setting),
        # hindsight labels ray-cast as always
        {"name": "pseudo_labels", "executable": "pseudo_labels", "params": [mp],
         "parameters": {"mode": "both", "online_raycast": False}},
        {"name": "player", "executable": "player", "required": False,
         "parameters": {"bag": str(bag), "rate": 0.0, "lockstep": True, "lockstep_nodes": ["pseudo_labels"],
                        "wait_for_nodes": ["recorder", "pose_intake", "mapper", "pseudo_labels"], "start_delay": 2.0}},
    ]
    path = tmp / "map_graph.yaml"
    path.write_text(yaml.safe_dump({"graph": {"name": "map", "use_sim_time": True, "nodes": nodes}}))
    node = SpinningNode("map_test")
    try:
        with launched(path) as g:
            g.wait_for_line("hindsight pseudo labels", 240)
            client = node.node.create_client(SaveMap, "/mapper/save_map")
            assert client.wait_for_service(timeout_sec=30)
            fut = client.call_async(SaveMap.Request(path=str(tmp / "saved")))
            wait_for(fut.done, 60, "the save_map response")
            res = fut.result()
            code = g.stop()
        assert code == 0, g.output
    finally:
        node.close()
    assert res.success, res.message
    return bag, out, res, g.output, tmp / "events.jsonl"


def pseudo_labels(out):
    ts = typestore()
    r = open_reader(out)
    labels = {0: {}, 1: {}}
    try:
        for c, _t, raw in r.messages():
            m = ts.deserialize_cdr(raw, c.msgtype)
            labels[int(m.mode)][stamp_of(m.header)] = image_array(m.label)
    finally:
        r.close()
    return labels


def test_ground_truth_pipeline_check(run):
    bag, out, _res, log, _events = run
    labels = pseudo_labels(out)
    frames = list(read_frames(bag))
    assert len(labels[0]) == 40 and len(labels[1]) == 40, log
    correct = labelled = valid = 0
    for bf in frames:
        lab, gt = labels[1][bf.frame.stamp_ns], bf.frame.labels
        m = (lab > 0) & (gt > 0)
        correct += int((lab[m] == gt[m]).sum())
        labelled += int(m.sum())
        valid += int((gt > 0).sum())
    acc, ratio = correct / labelled, labelled / valid
    print(f"GT pipeline check through the graph, 5 cm: sparse accuracy {acc:.3f}, labelled {ratio:.3f}")
    assert acc > 0.85 and ratio > 0.8


def test_online_labels_read_at_the_measured_points_without_the_ray_cast(run):
    bag, out, _res, _log, _events = run
    online = pseudo_labels(out)[0]
    correct = labelled = 0
    for bf in read_frames(bag):
        lab, gt = online[bf.frame.stamp_ns], bf.frame.labels
        m = (lab > 0) & (gt > 0)
        correct += int((lab[m] == gt[m]).sum())
        labelled += int(m.sum())
    print(f"online GT check, measured points only: sparse accuracy {correct / labelled:.3f}")
    assert correct / labelled > 0.85


def test_replica_matches_the_mappers_own_map(run):
    bag, out, res, _log, _events = run
    npz = next(f for f in res.files if f.endswith(".npz"))
    assert any(f.endswith(".ply") for f in res.files)
    saved = SemanticMap.load(npz)
    hindsight = pseudo_labels(out)[1]
    # the node refines its replica before the hindsight pass (refine: true by default) and each label in
    # 2D with its colour image (refine_2d, the dense CRF by default), reading each label at the frame's
    # measured depth (label_at_measured_depth); the same refinements of the mapper's own map must give
    # the same labels
    refined = refine(saved, RefineConfig())
    method = PARAMS["refine_2d"].default
    assert method == "crf" and PARAMS["label_at_measured_depth"].default
    same, memory = [], {}
    for bf in read_frames(bag):
        f = bf.frame
        _res, ids, _probs = view_label(saved, f.K, f.T_map_camera, f.width, f.height, table=refined.table,
                                       color=f.color, refine_2d_spec=method, memory=memory, depth=f.depth_m())
        same.append((ids[0] == hindsight[f.stamp_ns]).mean())
    assert min(same) >= 0.999, f"replica and mapper disagree on {1 - min(same):.4%} of a frame's pixels"


def test_hindsight_labels_carry_the_segment_confidence_and_their_count(run):
    _bag, out, _res, log, _events = run
    ts = typestore()
    r = open_reader(out)
    seen = {0: 0, 1: 0}
    try:
        for c, _t, raw in r.messages():
            m = ts.deserialize_cdr(raw, c.msgtype)
            if int(m.mode) == 0:                        # no ray cast, so no depth check (online_raycast false)
                assert m.depth_error_median != m.depth_error_median and m.labelled_ratio > 0.8, m.labelled_ratio
            sc = image_array(m.segment_confidence) if m.segment_confidence.width else None
            if int(m.mode) == 1:
                assert sc is not None and sc.shape == image_array(m.label).shape
                assert 0.0 <= sc.min() and sc.max() <= 1.0 and (sc > 0).mean() > 0.5
            else:
                assert sc is None                       # online labels are not refined
            assert m.task_label_count == (40 if int(m.mode) == 1 else 0)  # the pass's total, for the trainer
            seen[int(m.mode)] += 1
    finally:
        r.close()
    assert seen[0] == seen[1] == 40
    assert "refined:" in log and "segments" in log


def test_mapper_reports_its_largest_map_update(run):
    """Each rise of the largest map update is a run event (a soak lines RSS steps up with them); the
    first frame's update is the first rise, and the log names the rises of 10 % or more."""
    _bag, _out, _res, log, events = run
    marks = read_events(events, "update_high_water")
    assert marks, log
    sizes = [e["bytes"] for e in marks]
    assert sizes == sorted(set(sizes)) and sizes[0] > 0, marks
    assert all(e["blocks"] > 0 for e in marks) and marks[0]["frame_index"] <= marks[-1]["frame_index"], marks
    assert f"largest map update so far: {sizes[0] / 1e6:.2f} MB" in log
