"""What one keyframe costs the mapper and the pseudo-label node, as in the live graph, on one core.

The sample target's rooms (`bags/sample/target`, 200 frames of 320x240 at 30 Hz each), every
--every-th frame a keyframe (3: 10 keyframes/s), the shipped network's predictions computed first
(untimed). Then per keyframe, in order, as the two nodes do it (ROS-free: no serialisation, which
`./clseg bench map_updates` measures):

  mapper         SemanticMap.integrate of the frame, then export_blocks of the blocks it touched;
  pseudo labels  the replica's apply_blocks of that export, then the frame's online label
                 (view_label at the frame's measured depth, the node's default), which reads the
                 replica's top-k cache.

Each room starts from an empty map (a task's start clears it). The whole sequence is replayed
--repeats times on fresh maps and each keyframe's fastest time kept (the machine is shared); medians
and p95 over the keyframes after each room's first --skip, and the sum of the two nodes' medians: the
CPU a keyframe needs from them, against the 100 ms that 10 keyframes/s leave on one core.
The process pins itself to one core (--cpu), as bench mapper does.

    ./clseg bench keyframe [--every 3] [--repeats 3] [--bag bags/sample/target] [--cpu 0]
"""
from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # pin before any thread pool exists (Open3D's TBB sizes its pool from the mask)
    _cpu = int(sys.argv[sys.argv.index("--cpu") + 1]) if "--cpu" in sys.argv else 0
    os.sched_setaffinity(0, {_cpu})

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.common.paths import ROOT
from clseg_core.io.bag_io import read_frames
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label

STEPS = ("integrate", "export", "apply", "online label")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="clseg bench keyframe", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT / "bags" / "sample" / "target")
    ap.add_argument("--every", type=int, default=3, help="every k-th frame is a keyframe (3: 10/s at 30 Hz)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip", type=int, default=5, help="keyframes of each room left out (its map's first)")
    ap.add_argument("--cpu", type=int, default=0, help="the core to pin to")
    args = ap.parse_args(argv)
    if not args.bag.exists():
        print(f"[keyframe] error: {args.bag} does not exist (./clseg synth --sample makes the default)")
        return 1
    retain_freed_memory()
    import torch
    torch.set_num_threads(1)
    from clseg_core.learning.segmenter import Segmenter
    from clseg_nodes.params.mapper import PARAMS
    from clseg_nodes.params.semantic_map import map_kwargs
    from clseg_tools.eval.continual import load_model
    seg = Segmenter(load_model(SHIPPED_CHECKPOINT), (240, 320), threads=1)
    rooms: dict[int, list] = defaultdict(list)
    for bf in read_frames(args.bag):
        rooms[bf.task_id].append(bf.frame)
    keyframes = {t: [(f, *seg.predict(f.color)) for f in fr[::args.every]] for t, fr in sorted(rooms.items())}
    kwargs = map_kwargs(PARAMS.resolve())
    best: dict[tuple[int, int], dict[str, float]] = {}
    for _ in range(args.repeats):
        for task, kfs in keyframes.items():
            smap, replica = SemanticMap(**kwargs), SemanticMap(**kwargs)
            for i, (f, labels, ids, probs) in enumerate(kfs):
                version = smap.version
                t0 = time.perf_counter()
                smap.integrate(f, labels=labels, top_k_ids=ids, top_k_probs=probs)
                t1 = time.perf_counter()
                export = smap.export_blocks(smap.blocks_touched_since(version))
                t2 = time.perf_counter()
                replica.apply_blocks(export)
                t3 = time.perf_counter()
                view_label(replica, f.K, f.T_map_camera, f.width, f.height, depth=f.depth_m())
                t4 = time.perf_counter()
                ms = dict(zip(STEPS, np.diff([t0, t1, t2, t3, t4]) * 1e3))
                old = best.setdefault((task, i), ms)
                for k in STEPS:
                    old[k] = min(old[k], ms[k])
    kept = [v for (_task, i), v in sorted(best.items()) if i >= args.skip]
    print(f"{args.bag}: {len(keyframes)} rooms, {sum(len(k) for k in keyframes.values())} keyframes (every "
          f"{args.every}: {30.0 / args.every:.0f}/s at 30 Hz), {len(kept)} measured, fastest of {args.repeats} "
          f"passes, one core\n")
    print("| node | step | median [ms] | p95 [ms] |")
    print("|---|---|---:|---:|")
    med = {}
    for k in STEPS:
        v = np.array([m[k] for m in kept])
        med[k] = float(np.median(v))
        node = "mapper" if k in ("integrate", "export") else "pseudo labels"
        print(f"| {node} | {k} | {med[k]:.1f} | {np.percentile(v, 95):.1f} |")
    mapper = np.array([m["integrate"] + m["export"] for m in kept])
    labels_ = np.array([m["apply"] + m["online label"] for m in kept])
    print(f"| mapper | all | {np.median(mapper):.1f} | {np.percentile(mapper, 95):.1f} |")
    print(f"| pseudo labels | all | {np.median(labels_):.1f} | {np.percentile(labels_, 95):.1f} |")
    both = float(np.median(mapper + labels_))
    print(f"\nboth nodes: {both:.1f} ms a keyframe median: {100 * both / (1000 * args.every / 30.0):.0f} % of one "
          f"core at {30.0 / args.every:.0f} keyframes/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
