"""Supervised Fast-SCNN training from standard bags (clseg_core.learning.training.train) on the command line.

    python -c "from clseg_tools.train_cli import main; main(['--bag', 'bags/x', '--out', 'runs/x'])"

Prints the final metrics as JSON on stdout; progress and logs go to stderr. Exit code 0 on
success, 1 when the bags, the settings or a checkpoint are refused (the message says why).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from pathlib import Path

# Busy-waiting OpenMP threads collapse when the cores are shared (measured here at load 4 on 2
# cores: 2 threads 1.4 images/s, with passive waiting 6.9). It only takes effect when set before
# torch loads its OpenMP runtime, hence here, before clseg_core is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be HxW, e.g. 240x320, not {text!r}") from None
    if h < 8 or w < 8:
        raise argparse.ArgumentTypeError(f"size {text} is too small (at least 8x8)")
    return h, w


def _jitter(text: str) -> tuple[float, float, float, float]:
    try:
        b, c, s, h = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--jitter needs four numbers B,C,S,H, not {text!r}") from None
    return b, c, s, h


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train", description="Train Fast-SCNN on the labelled frames of clseg bags "
                                "(split 0 trains, split 1 validates).")
    p.add_argument("--bag", type=Path, action="append", default=[], help="a standard-layout bag (repeatable)")
    p.add_argument("--bank", type=Path, action="append", default=[],
                   help="a pre-training bank folder (./clseg synth --pretrain-bank): all its bags (repeatable)")
    p.add_argument("--out", type=Path, required=True, help="output folder for the epoch checkpoints")
    p.add_argument("--epochs", type=int, default=25, help="epochs (thesis: 25)")
    p.add_argument("--batch-size", type=int, default=16, help="batch size (thesis: 16)")
    p.add_argument("--lr-max", type=float, default=0.05, help="OneCycle peak learning rate (thesis: 0.05)")
    p.add_argument("--lr-start", type=float, default=1e-5, help="OneCycle initial learning rate (thesis: 1e-5)")
    p.add_argument("--size", type=_size, default=(240, 320), help="training size HxW (default 240x320)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", type=Path, default=None, help="an epoch_NNN.safetensors of an interrupted run")
    p.add_argument("--init", type=Path, default=None, help="start from these weights (fine-tuning)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--device", default="cpu", help="cpu (the reproducible recipe) or cuda where a GPU is at hand")
    p.add_argument("--no-augment", action="store_true", help="train without augmentation")
    p.add_argument("--jitter", type=_jitter, default=(0.3, 0.3, 0.3, 0.05),
                   help="colour jitter brightness,contrast,saturation,hue (thesis: 0.3,0.3,0.3,0.05)")
    p.add_argument("--keep", type=int, default=3, help="epoch checkpoints to keep (0: all)")
    p.add_argument("--fp16-export", type=Path, default=None,
                   help="also write the final weights as an fp16 weights-only checkpoint here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.bag and not args.bank:
        parser.error("give at least one --bag or --bank")
    logging.basicConfig(level=logging.INFO, format="[train] %(message)s", stream=sys.stderr)
    from clseg_core.io.bag_io import BagError
    from clseg_core.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from clseg_core.learning.fast_scnn import ARCHITECTURE
    from clseg_core.learning.training import DEFAULT_NUM_CLASSES, train

    from clseg_core.sim.pretrain_bank import bank_bags
    try:
        bags = list(args.bag) + [b for root in args.bank for b in bank_bags(root)]
    except FileNotFoundError as exc:
        print(f"[train] error: {exc}", file=sys.stderr)
        return 1
    try:
        result = train(bags, args.out, epochs=args.epochs, batch_size=args.batch_size, lr_max=args.lr_max,
                       input_size=args.size, seed=args.seed, resume=args.resume, threads=args.threads,
                       lr_start=args.lr_start, augment=not args.no_augment, progress=not args.quiet,
                       keep_checkpoints=args.keep or None, init_checkpoint=args.init, jitter=args.jitter,
                       device=args.device)
        if args.fp16_export is not None:
            if result["checkpoint"] is None:
                raise CheckpointError("no checkpoint was written, nothing to export")
            state, meta = load_checkpoint(Path(result["checkpoint"]), ARCHITECTURE, DEFAULT_NUM_CLASSES)
            args.fp16_export.parent.mkdir(parents=True, exist_ok=True)
            save_checkpoint(args.fp16_export, state, meta, fp16=True)
            result["fp16_export"] = str(args.fp16_export)
    except (BagError, CheckpointError, ValueError) as exc:
        print(f"[train] error: {exc}", file=sys.stderr)
        return 1
    summary = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in result.items() if k != "history"}
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
