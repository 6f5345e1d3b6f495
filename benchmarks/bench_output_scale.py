"""What the segmentation node's `output_scale` costs in accuracy: Acc / mIoU of the shipped
checkpoint on the test frames of the sample's source and target bags, with the per-pixel top-k
computed at each fraction of the network input and the labels nearest-upsampled (as the node does),
over all test frames and per task (room).

    ./clseg bench output_scale [--scales 1.0,0.5,0.25,0.125] [--bags bags/sample/source,bags/sample/target]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.common.metrics import ConfusionMatrix
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.segmenter import Segmenter
from clseg_core.learning.training import SPLIT_TEST, load_frames
from clseg_core.common.paths import ROOT



def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scales", default="1.0,0.5,0.25,0.125")
    ap.add_argument("--bags", default="bags/sample/source,bags/sample/target")
    ap.add_argument("--checkpoint", default=str(SHIPPED_CHECKPOINT))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    retain_freed_memory()
    from clseg_tools.eval.continual import load_model
    model = load_model(Path(args.checkpoint))
    print(f"output_scale vs accuracy: {args.checkpoint}, test frames, network input 320x240")
    for bag in args.bags.split(","):
        path = ROOT / bag if not Path(bag).is_absolute() else Path(bag)
        if not path.exists():
            print(f"  {bag}: not found (./clseg synth --sample makes the sample)")
            continue
        frames = load_frames([path], (240, 320), SPLIT_TEST)
        for scale in (float(s) for s in args.scales.split(",")):
            seg = Segmenter(model, (240, 320), threads=args.threads, output_scale=scale)
            cms = {t: ConfusionMatrix(NUM_CLASSES) for t in ["all", *sorted(set(frames.task_ids.tolist()))]}
            for image, label, task in zip(frames.images, frames.labels, frames.task_ids):
                pred = seg.predict(image)[0]
                cms["all"].update(pred, label)
                cms[int(task)].update(pred, label)
            per_task = "; ".join(f"task {t} {100 * c.summary()['acc']:.1f} / {100 * c.summary()['miou']:.1f}"
                                 for t, c in cms.items() if t != "all")
            r = cms["all"].summary()
            print(f"  {bag} ({len(frames)} frames), output_scale {scale}: Acc {100 * r['acc']:.2f}  mIoU "
                  f"{100 * r['miou']:.2f}  (Acc / mIoU per task: {per_task})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
