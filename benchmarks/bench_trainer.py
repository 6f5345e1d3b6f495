"""`./clseg bench trainer`: training throughput of the continual trainer (images/s).

Decodes the labelled training frames of a bag into replay-buffer samples (JPEG + packed labels, as
the trainer node stores them), puts a P-10 share into the buffer as an earlier task, and trains the
rest as the current task for a fixed number of steps with the thesis's adaptive replay. Prints
images/s for each configuration given, all measured in the same run (the first step is a warm-up
and not counted).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT, load_weights
from clseg_core.learning.continual import Budget, ContinualTrainer, TrainerConfig, ground_truth_samples
from clseg_core.learning.fast_scnn import ARCHITECTURE, build_model
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.learning.replay_buffer import BufferConfig, ReplayBuffer
from clseg_core.common.paths import ROOT



def size(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="clseg bench trainer", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT / "bags/sample/target", help="bag with ground truth")
    ap.add_argument("--frames", type=int, default=80, help="training frames to use")
    ap.add_argument("--steps", type=int, default=12, help="steps per configuration (after one warm-up step)")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--input-size", type=size, default=(240, 320), help="HxW")
    ap.add_argument("--crops", default="none,160x224", help="comma-separated crop sizes HxW ('none' = full)")
    args = ap.parse_args(argv)
    retain_freed_memory()  # as in every node process (clseg_core.common.allocator)
    torch.set_num_threads(args.threads)
    samples = ground_truth_samples(args.bag, args.input_size, limit=args.frames)
    print(f"{len(samples)} samples from {args.bag}, {samples[0].nbytes / 1e3:.1f} kB each encoded; batch "
          f"{args.batch_size}, {args.threads} threads, input {args.input_size[0]}x{args.input_size[1]}")
    model = build_model(NUM_CLASSES)
    print("| crop | steps | images | replayed | images/s | s/step |")
    print("|---|---|---|---|---|---|")
    for crop_text in args.crops.split(","):
        crop = None if crop_text == "none" else size(crop_text)
        load_weights(model, SHIPPED_CHECKPOINT, ARCHITECTURE, NUM_CLASSES)
        buffer = ReplayBuffer(BufferConfig(), seed=0)
        buffer.add_task(0, samples[: len(samples) // 2])
        trainer = ContinualTrainer(model, buffer, TrainerConfig(batch_size=args.batch_size, input_size=args.input_size,
                                                                crop_size=crop))
        trainer.begin_task(1)
        for s in samples[len(samples) // 2:]:
            trainer.add(s)
        trainer.train(Budget(steps=1))  # warm-up
        t0 = time.perf_counter()
        r = trainer.train(Budget(steps=args.steps))
        dt = time.perf_counter() - t0
        print(f"| {crop_text} | {r.steps} | {r.images} | {r.replayed} | {r.images / dt:.2f} | {dt / r.steps:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
