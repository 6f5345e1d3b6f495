"""`./clseg eval --bag IN --out OUT [--tracks ...]`: the command line of the evaluation.

One pass of the graph (clseg_tools.eval.evaluate) or, with ``--tracks``, the whole continual run
(clseg_tools.eval.continual_run), optionally with the trainer on a second host (clseg_tools.eval.two_hosts).
Both modules are imported from here, so neither imports the other's command line.
"""
from __future__ import annotations

import argparse
import os
import random
import sys
import time
from pathlib import Path

from clseg_core.io.bag_io import BagError
from clseg_tools.eval import continual_run, evaluate
from clseg_tools.eval.evaluate import PARAMS, _single_pass, has_ground_truth
from clseg_tools.eval.two_hosts import TwoHosts


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="clseg eval", description=evaluate.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, required=True, help="input bag (standard layout; with ground truth for scores, without for the label-free report)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (must not exist)")
    ap.add_argument("--checkpoint", type=Path, default=None, help="network weights (default: the shipped checkpoint)")
    ap.add_argument("--params", type=Path, default=PARAMS / "segmentation.yaml", help="segmentation parameter file")
    ap.add_argument("--map-params", type=Path, default=PARAMS / "mapper.yaml", help="mapper / pseudo-label parameters")
    ap.add_argument("--no-map", action="store_true", help="network predictions only (no mapper, no pseudo labels)")
    ap.add_argument("--record-probabilities", action="store_true",
                    help="also record the network's top-k probabilities in OUT/outputs (large: ~9 MB a 640x480 frame)")
    ap.add_argument("--tracks", default="none",
                    help="continual-learning tracks, comma-separated: self_supervised (the closed loop through the "
                         "graph: trainer on pseudo labels), supervised (trainer core on ground truth); 'none' = "
                         "one pass of the graph without training (default)")
    ap.add_argument("--pretrain-bag", type=Path, default=None,
                    help="bag of the pre-training task 0 (ground truth): column 0 of the accuracy matrix and the "
                         "buffer's task-0 samples; required with --tracks")
    ap.add_argument("--replay", choices=("replay", "none", "both"), default="replay",
                    help="with the replay buffer (trainer parameters), without (F-0), or both in one run")
    ap.add_argument("--joint", action="store_true",
                    help="also train the joint reference (all tasks' ground truth at once) for Omega_F")
    ap.add_argument("--rounds", type=int, default=1,
                    help="self-supervised: map -> pseudo labels -> retrain rounds (thesis 5.1.2); round r starts "
                         "from round r-1's final network")
    ap.add_argument("--trainer-params", type=Path, default=PARAMS / "trainer.yaml", help="trainer parameter file")
    ap.add_argument("--two-hosts", action="store_true",
                    help="with --tracks self_supervised: run the trainer on a second host as far as DDS can tell (a "
                         "network namespace joined by a veth pair; needs root) and report what crossed the link")
    ap.add_argument("--seeds", type=int, default=1,
                    help="with --tracks: run N times with trainer seeds s0 .. s0+N-1 (s0 from the trainer parameter "
                         "file) and report the mean +- sd of every figure (each run in OUT/seed_<s>/)")
    args = ap.parse_args(argv)
    tracks = [t for t in args.tracks.split(",") if t and t != "none"]
    bad = sorted(set(tracks) - {"self_supervised", "supervised"})
    errors = []
    if bad:
        errors.append(f"unknown tracks {bad}; use self_supervised and/or supervised")
    if tracks and args.pretrain_bag is None:
        errors.append("--tracks needs --pretrain-bag (the pre-training task's bag, e.g. bags/sample/source)")
    if "self_supervised" in tracks and args.no_map:
        errors.append("the self_supervised track needs the map (drop --no-map)")
    if args.two_hosts and "self_supervised" not in tracks:
        errors.append("--two-hosts puts the trainer on a second host: it needs --tracks self_supervised")
    if args.rounds < 1:
        errors.append("--rounds must be at least 1")
    if args.seeds < 1 or (args.seeds > 1 and not tracks):
        errors.append("--seeds must be at least 1 and needs --tracks")
    if tracks and args.bag.exists() and not errors and not has_ground_truth(args.bag):
        errors.append(f"{args.bag} has no /ground_truth/labels: the continual-learning tracks score against ground "
                      "truth; run without --tracks for the label-free report")
    if args.out.exists():
        errors.append(f"{args.out} exists already; choose a new output folder")
    if errors:
        for e in errors:
            print(f"[eval] error: {e}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True)
    _private_domain()
    try:
        if not tracks:
            return _single_pass(args)
        if not args.two_hosts:
            return continual_run.run(args, tracks)
        with TwoHosts(args.out / "two_hosts") as hosts:
            print(f"[eval] two hosts: robot {hosts.robot.netns} ({hosts.robot.address}), trainer "
                  f"{hosts.trainer.netns} ({hosts.trainer.address}), joined by a veth pair", flush=True)
            args.hosts = hosts
            return continual_run.run(args, tracks)
    except (BagError, RuntimeError, ValueError) as exc:  # TwoHostsError is a RuntimeError
        print(f"[eval] error: {exc}", file=sys.stderr)
        return 1


def _private_domain() -> None:
    """An evaluation graph is a closed world: unless ROS_DOMAIN_ID is set, it gets a random domain of
    its own, so that two evaluations (or an evaluation and a live graph) on one machine never
    exchange messages. Measured: a second `./clseg eval` started beside a running one fed its frames
    into the first one's nodes."""
    if os.environ.get("ROS_DOMAIN_ID", "").strip():
        return
    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid() ^ time.time_ns()).randint(1, 100))
    print(f"[eval] ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (a domain of its own; set ROS_DOMAIN_ID to choose one, "
          "e.g. to watch the graph)", flush=True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
