"""`./clseg eval` on a recording without ground truth (a user's own robot data): the label-free report
(pseudo-label coverage, network agreement, ray-cast vs measured depth, map diagnostics), the example
picture, compact outputs; the continual tracks are refused with the reason."""
from __future__ import annotations

import json
from dataclasses import replace

import cv2
import pytest

from clseg_core.io.bag_io import FrameBagWriter, SPLIT_TRAIN, open_reader
from clseg_core.sim.sample import SceneSpec, synth_scenes
from clseg_tools.eval import cli as eval_cli

SIZE = (320, 240)


@pytest.fixture(scope="module")
def unlabeled(tmp_path_factory):
    path = tmp_path_factory.mktemp("unlabeled") / "room"
    with FrameBagWriter(path) as w:
        for scene in synth_scenes([SceneSpec("target_night", 7, 30, 1)], *SIZE):
            for f in scene.frames():
                w.write_frame(replace(f, labels=None), task_id=1, split=SPLIT_TRAIN)
    return path


def test_label_free_report(unlabeled, tmp_path):
    out = tmp_path / "eval"
    assert eval_cli.main(["--bag", str(unlabeled), "--out", str(out)]) == 0
    result = json.loads((out / "report.json").read_text())
    assert result["label_free"] and result["frames_predicted"] == 30
    r = result["all"]
    assert r["pseudo_online"]["coverage"] > 0.5 and r["pseudo_hindsight"]["coverage"] > 0.5, r
    assert 0.3 < r["pseudo_hindsight"]["network_agreement"] <= 1.0, r
    # the map is made from these depths: it must explain them to within a few centimetres
    assert r["depth_error_median_m"] < 0.03 and r["depth_inlier_ratio"] > 0.8, r
    assert r["raycast_ms_median"] > 0
    assert any("memory MB" in v for v in result["map"].values()), result["map"]
    md = (out / "report.md").read_text()
    assert "no ground truth" in md and "nan" not in md.lower()
    picture = cv2.imread(str(out / "examples.png"))
    assert picture is not None and picture.shape[1] == 3 * SIZE[0]  # image | network | pseudo label
    with open_reader(out / "outputs") as reader:
        assert "/segmentation/probabilities" not in reader.topics and "/pseudo_labels" in reader.topics


def test_continual_tracks_need_ground_truth(unlabeled, tmp_path, capsys):
    code = eval_cli.main(["--bag", str(unlabeled), "--pretrain-bag", str(unlabeled), "--out", str(tmp_path / "o"),
                          "--tracks", "self_supervised"])
    assert code == 1 and "has no /ground_truth/labels" in capsys.readouterr().err


def test_pseudo_labels_with_a_2d_refinement(unlabeled, tmp_path):
    """The pseudo-label node's refine_2d option through the graph: a label comes out for every frame,
    online (not refined: refine_2d_online is off) and in hindsight (SLIC-refined)."""
    import yaml
    from ros_helpers import ROOT
    params = yaml.safe_load((ROOT / "params" / "mapper.yaml").read_text())
    params["/**"]["ros__parameters"]["refine_2d"] = "slic"
    path = tmp_path / "mapper_slic.yaml"
    path.write_text(yaml.safe_dump(params))
    out = tmp_path / "eval"
    assert eval_cli.main(["--bag", str(unlabeled), "--out", str(out), "--map-params", str(path)]) == 0
    r = json.loads((out / "report.json").read_text())["all"]
    assert r["pseudo_online"]["labels"] == 30 and r["pseudo_hindsight"]["labels"] == 30, r
    assert r["pseudo_hindsight"]["coverage"] > 0.5, r
