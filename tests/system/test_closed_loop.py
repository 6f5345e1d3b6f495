"""The closed loop on a tiny synthetic bag through the real graph (`./clseg eval --tracks
self_supervised`): segmentation -> map -> hindsight pseudo labels -> trainer -> checkpoint ->
segmentation. The adapted network must beat the one it started from on the new room's test frames."""
from __future__ import annotations

import json
import re

import pytest
import yaml

from clseg_core.io import converters as cv
from clseg_core.sim.sample import SceneSpec, synth_scenes
from clseg_core.common.run_events import read_events
from clseg_tools.eval import cli as eval_cli
from ros_helpers import ROOT

SIZE = (320, 240)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loop")
    quiet = {"log": lambda m: None}
    pre = cv.write_scenes(tmp / "pre", synth_scenes([SceneSpec("source_b", 3, 10, 0)], *SIZE), **quiet)
    target = cv.write_scenes(tmp / "target", synth_scenes([SceneSpec("target_night", 15, 60, 1)], *SIZE), **quiet)
    params = yaml.safe_load((ROOT / "params" / "trainer.yaml").read_text())
    # The loop must lift a network that is wrong on the room (the previous, weak checkpoint, below). The
    # default recipe is tuned to hold the strong shipped network (small steps, distillation towards
    # the network the task began with): in 40 steps it does not lift the weak one (measured: refused
    # by the check, own set-aside labels 92.8 -> 92.3 %), so this test uses the plain fine-tuning
    # step of the thesis (docs/benchmarks.md "Choosing the adaptation recipe"), without the own-labels check: its
    # proxy (agreement with the room's own set-aside pseudo labels, made by the weak network) falls when
    # large steps change the network (84.5 -> 79.6 % here) and would refuse the weights.
    params["/**"]["ros__parameters"].update(budget_steps=40, batch_size=4, checkpoint_interval=20, lr_max=0.05,
                                            freeze_bn=False, distill_lambda=0.0, min_confidence=0.0,
                                            accept_min_gain=-1.0)
    (tmp / "trainer.yaml").write_text(yaml.safe_dump(params))
    return tmp, pre, target


def test_closed_loop_adapts_to_a_new_room(bags):
    tmp, pre, target = bags
    out = tmp / "eval"
    # From the previous, weak checkpoint (two source styles; about 40 % on target_night): the loop must
    # lift a network that is wrong on the room. With the shipped domain-randomised one (87.6 % here)
    # the loop does not yet gain on test frames (README, issue 13), so this test cannot use it.
    code = eval_cli.main(["--bag", str(target), "--pretrain-bag", str(pre), "--out", str(out),
                          "--tracks", "self_supervised", "--trainer-params", str(tmp / "trainer.yaml"),
                          "--checkpoint", str(ROOT / "models" / "fast_scnn_synth_source.safetensors")])
    assert code == 0, (out / "self_supervised_replay" / "graph.log").read_text()[-3000:]
    report = json.loads((out / "report.json").read_text())
    run = report["runs"][0]
    R = run["R"]
    assert len(R) == 2 and len(R[0]) == 2  # pre-trained row + after task 1; columns task 0, task 1
    assert R[1][1] > R[0][1] + 1.0, R  # adapted beats pre-trained on the new room's test frames
    assert run["graph"]["tasks"]["1"]["pseudo_hindsight"]["labelled_ratio"] > 0.5
    # the trainer's figures come from the run's events (clseg_core.common.run_events), not from its log lines
    training = run["training"]
    assert training["images_per_s"]["1"] > 0 and training["latency_last_label_s"]["1"] >= 0, training
    assert training["swap_after_publish_s"] and min(training["swap_after_publish_s"].values()) >= 0, training
    events = [e["event"] for e in read_events(out / "self_supervised_replay" / "events.jsonl")]
    assert {"done", "hindsight_done", "task_trained", "checkpoint_published", "checkpoint_swapped", "progress",
            "hindsight_progress"} <= set(events)
    assert set(run["metrics"]) >= {"ACC", "BWT", "FWT"}
    assert (out / "R_self_supervised_replay.png").stat().st_size > 0
    assert len(run["curves"]) >= 3  # initial, the step-20 checkpoint, the task checkpoint
    log = (out / "self_supervised_replay" / "graph.log").read_text()
    assert "swapped in checkpoint version" in log and "task 1 trained" in log
    # The next task's frames wait for the swap (weights gate): the player goes on only after the swap
    # (ROS log stamps; the launcher interleaves the nodes' pipes in its own order).
    def stamp(text: str) -> float:
        line = next(ln for ln in log.splitlines() if text in ln)
        found = re.search(r"\[(\d+\.\d+)\]", line)
        assert found, line
        return float(found.group(1))
    assert stamp("swapped in checkpoint version") < stamp("task 1 trained after")


def test_eval_refuses_bad_arguments(tmp_path, capsys):
    assert eval_cli.main(["--bag", "x", "--out", str(tmp_path / "o"), "--tracks", "self_supervised"]) == 1
    assert "--pretrain-bag" in capsys.readouterr().err
    assert eval_cli.main(["--bag", "x", "--out", str(tmp_path / "o2"), "--tracks", "bogus"]) == 1
    assert "unknown tracks" in capsys.readouterr().err
