"""How well pre-trained checkpoints generalise: Acc / mIoU per evaluation set and per room, and the
per-class IoU on the held-out rooms (the support matrix), for one or more checkpoints side by side.

    ./clseg bench pretrain [--checkpoint A.safetensors --checkpoint B.safetensors] [--per-class]

Sets (test frames, network input 240x320, argmax over classes 1..40):
    source_val    the bundled sample's source rooms, test split (task 0)
    bank_val      the pre-training bank's validation rooms (where the recipe was tuned)
    target        the bundled sample's target rooms, test split, per task (room left to adapt)
    full_shift    target_warm / target_dark rooms (report only)
    holdout       three hand-made styles never in the bank (report only)
The report-only rooms are generated on first use into bags/report (clseg_core.sim.pretrain_bank).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.common.metrics import ConfusionMatrix
from clseg_core.common.nyu40 import CLASS_NAMES, NUM_CLASSES
from clseg_core.learning.training import SPLIT_TEST, load_frames
from clseg_core.common.paths import ROOT

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT


def _sets(bank: Path, report: Path) -> dict[str, Path]:
    from clseg_core.sim.pretrain_bank import ensure_report_sets
    sets = {"source_val": ROOT / "bags" / "sample" / "source", "bank_val": bank / "val",
            "target": ROOT / "bags" / "sample" / "target"}
    sets.update(ensure_report_sets(report, log=lambda m: print(f"  [report sets] {m}", flush=True)))
    return sets


def _room_name(set_name: str, task: int) -> str:
    """The room of a task of a known set (the report sets number their rooms from 1)."""
    from clseg_core.sim.pretrain_bank import REPORT_SETS
    from clseg_core.sim.sample import TARGET
    if set_name in REPORT_SETS and 1 <= task <= len(REPORT_SETS[set_name]):
        return REPORT_SETS[set_name][task - 1].name
    if set_name == "target":
        return next((s.name for s in TARGET if s.task_id == task), "")
    return ""


def _confusions(model, frames, batch_size: int = 8) -> dict[str | int, ConfusionMatrix]:
    import torch

    from clseg_core.learning.segmenter import normalize
    cms: dict[str | int, ConfusionMatrix] = {"all": ConfusionMatrix(NUM_CLASSES)}   # "all", task ids
    model.eval()
    with torch.inference_mode():
        for start in range(0, len(frames), batch_size):
            x = normalize(torch.from_numpy(frames.images[start:start + batch_size]))
            pred = (model(x)[:, 1:].argmax(dim=1) + 1).numpy()
            for p, lab, task in zip(pred, frames.labels[start:start + batch_size],
                                    frames.task_ids[start:start + batch_size]):
                cms["all"].update(p, lab)
                cms.setdefault(int(task), ConfusionMatrix(NUM_CLASSES)).update(p, lab)
    return cms


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", action="append", type=Path, default=[],
                    help=f"a Fast-SCNN checkpoint (repeatable; default {DEFAULT_CHECKPOINT.relative_to(ROOT)})")
    ap.add_argument("--bank", type=Path, default=ROOT / "bags" / "pretrain_bank")
    ap.add_argument("--report-dir", type=Path, default=ROOT / "bags" / "report")
    ap.add_argument("--sets", default="source_val,bank_val,target,full_shift,holdout")
    ap.add_argument("--per-class", default="holdout", help="sets whose per-class IoU is printed (comma list)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    retain_freed_memory()
    import torch
    torch.set_num_threads(args.threads)
    from clseg_tools.eval.continual import load_model
    checkpoints = args.checkpoint or [DEFAULT_CHECKPOINT]
    models = {str(c): load_model(c) for c in checkpoints}
    available = _sets(args.bank, args.report_dir)
    wanted = [s for s in args.sets.split(",") if s]
    per_class_sets = {s for s in args.per_class.split(",") if s}
    names = [Path(c).name for c in checkpoints]
    print("| set | room | " + " | ".join(f"{n} Acc / mIoU" for n in names) + " |")
    print("|---|---|" + "---|" * len(names))
    per_class: dict[str, list[np.ndarray]] = {}
    support: dict[str, np.ndarray] = {}
    for name in wanted:
        path = available.get(name)
        if path is None or not path.exists():
            print(f"| {name} | – | not found: {path} (./clseg synth --sample / --pretrain-bank) |")
            continue
        frames = load_frames([path], (240, 320), SPLIT_TEST)
        rows: dict[str | int, list[str]] = {}
        for ckpt, model in models.items():
            cms = _confusions(model, frames)
            for key, cm in cms.items():
                r = cm.summary()
                rows.setdefault(key, []).append(f"{100 * r['acc']:.1f} / {100 * r['miou']:.1f}")
            if name in per_class_sets:
                per_class.setdefault(name, []).append(cms["all"].iou_per_class())
                support[name] = cms["all"].matrix.sum(axis=1)   # ground-truth pixels per class
        for key in ["all", *sorted(k for k in rows if k != "all")]:
            if key == "all" or len(rows) > 2:
                label = f"all ({len(frames)} frames)" if key == "all" else f"task {key} {_room_name(name, int(key))}"
                print(f"| {name} | {label} | " + " | ".join(rows[key]) + " |")
    for name, ious in per_class.items():
        pixels = support[name]
        print(f"\nper-class IoU on {name} (classes present in its labels, by share of labelled pixels):")
        print("| class | share of pixels | " + " | ".join(names) + " |")
        print("|---|---|" + "---|" * len(names))
        for c in sorted(range(1, NUM_CLASSES), key=lambda c: -pixels[c]):
            if pixels[c] == 0:
                continue
            vals = [iou[c] for iou in ious]
            print(f"| {CLASS_NAMES[c]} | {100 * pixels[c] / pixels[1:].sum():.1f} % | "
                  + " | ".join("–" if np.isnan(v) else f"{100 * v:.1f}" for v in vals) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
