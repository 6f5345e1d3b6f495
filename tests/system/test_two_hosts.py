"""The closed loop with the trainer on a second host as far as DDS can tell (`./clseg eval --two-hosts`):
two network namespaces joined by a veth pair, UDP only on the link for the trainer (no loopback, no
shared memory). Pseudo labels and frames must reach the trainer and its checkpoints the segmentation
node, across the link, and the namespaces must be gone afterwards, also when making them fails."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest
import yaml

from clseg_core.io import converters as cv
from clseg_core.sim.sample import SceneSpec, synth_scenes
from clseg_tools.eval import cli as eval_cli
from clseg_tools.eval.two_hosts import TwoHosts, TwoHostsError
from ros_helpers import ROOT


def _can_make_namespaces() -> bool:
    """Whether this machine lets us make the two hosts at all (root, iproute2, veth): a sandbox without
    CAP_NET_ADMIN or the veth driver skips these tests rather than failing them."""
    if shutil.which("ip") is None or os.geteuid() != 0:
        return False
    try:
        with TwoHosts(Path(tempfile.mkdtemp(prefix="clseg-probe-")), tag="98"):
            return True
    except TwoHostsError:
        return False


pytestmark = pytest.mark.skipif(not _can_make_namespaces(), reason="needs root and iproute2 (ip netns)")


def _namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def test_failed_set_up_leaves_nothing(tmp_path):
    hosts = TwoHosts(tmp_path, tag="97")
    subprocess.run(["ip", "netns", "add", hosts.trainer.netns], check=True)  # taken: the second `netns add` fails
    try:
        with pytest.raises(TwoHostsError, match="netns add"):
            hosts.open()
        assert hosts.robot.netns not in _namespaces()  # the one it made is gone again
    finally:
        subprocess.run(["ip", "netns", "delete", hosts.trainer.netns], capture_output=True)


def test_closed_loop_across_two_hosts(tmp_path):
    quiet = {"log": lambda m: None}
    pre = cv.write_scenes(tmp_path / "pre", synth_scenes([SceneSpec("source_b", 3, 8, 0)], 320, 240), **quiet)
    target = cv.write_scenes(tmp_path / "target", synth_scenes([SceneSpec("target_night", 15, 40, 1)], 320, 240), **quiet)
    params = yaml.safe_load((ROOT / "params" / "trainer.yaml").read_text())
    # A short plain fine-tuning from the weak checkpoint (as test_closed_loop): the weights must change.
    params["/**"]["ros__parameters"].update(budget_steps=20, batch_size=4, lr_max=0.05, freeze_bn=False,
                                            distill_lambda=0.0, min_confidence=0.0, accept_min_gain=-1.0,
                                            accept_max_drop=1.0)
    (tmp_path / "trainer.yaml").write_text(yaml.safe_dump(params))
    out = tmp_path / "eval"
    code = eval_cli.main(["--bag", str(target), "--pretrain-bag", str(pre), "--out", str(out), "--two-hosts",
                          "--tracks", "self_supervised", "--trainer-params", str(tmp_path / "trainer.yaml"),
                          "--checkpoint", str(ROOT / "models" / "fast_scnn_synth_source.safetensors")])
    log = (out / "self_supervised_replay" / "graph.log").read_text()
    assert code == 0, log[-3000:]
    assert f"clseg-{os.getpid() % 100000}-" not in _namespaces()  # eval_cli.main ran in this process
    assert "network namespace" in log and "swapped in checkpoint version" in log
    run = json.loads((out / "report.json").read_text())["runs"][0]
    link = run["graph"]["link"]
    topics = link["topics"]
    assert topics["/pseudo_labels/hindsight"]["messages"] > 0 and topics["/frames/colour"]["messages"] > 0
    assert topics["/checkpoints"]["messages"] >= 1
    assert run["training"]["swap_after_publish_s"]  # published on the trainer host, swapped in on the robot
    # What the topics carried went over the veth pair (each way at least what was counted on that side).
    to_trainer = sum(v["MB"] for v in topics.values() if v["direction"] == "robot -> trainer")
    to_robot = sum(v["MB"] for v in topics.values() if v["direction"] == "trainer -> robot")
    assert link["link_MB"]["robot_to_trainer"] >= 0.95 * to_trainer > 0
    assert link["link_MB"]["trainer_to_robot"] >= 0.95 * to_robot > 0
    assert run["R"][1][1] != run["R"][0][1]  # the trainer's weights reached the evaluation
    assert "Two hosts" in (out / "report.md").read_text()
