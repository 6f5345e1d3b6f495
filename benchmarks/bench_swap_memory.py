"""Resident memory of the onnxruntime segmenter across checkpoint hot swaps, as the segmentation node
does them (the re-export in one thread, frames segmented in another), with the nodes' allocator
settings (clseg_core/common/allocator.py), and with glibc's own malloc arenas beside it.

    ./clseg bench swap_memory [--swaps 8] [--frames 30]

Each setting runs in a fresh process (malloc settings hold for a process's life). Prints the RSS after
the first frames and after every swap.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import threading


def measure(swaps: int, frames: int, arenas: int, trim: bool) -> list[float]:
    from clseg_core.common.allocator import release_freed_memory, retain_freed_memory
    retain_freed_memory(arenas=arenas)
    import numpy as np
    import torch
    torch.set_num_threads(1)
    from clseg_core.learning.fast_scnn import FastSCNN
    from clseg_core.learning.segmenter import OnnxSegmenter

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 1e6

    torch.manual_seed(0)
    model = FastSCNN().eval()
    seg = OnnxSegmenter.from_model(model, (240, 320))
    image = np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8)

    def in_thread(fn, *args) -> None:
        t = threading.Thread(target=fn, args=args)
        t.start()
        t.join()

    def segment() -> None:
        for _ in range(frames):
            seg.predict(image)

    in_thread(segment)
    out = [rss_mb()]
    for _ in range(swaps):
        state = {k: v + 1e-3 * torch.randn_like(v) if v.is_floating_point() else v for k, v in model.state_dict().items()}
        in_thread(seg.load_state_dict, state)
        del state
        if trim:                  # as the segmentation node does after a swap
            release_freed_memory()
        in_thread(segment)
        out.append(rss_mb())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--swaps", type=int, default=8)
    ap.add_argument("--frames", type=int, default=30, help="frames segmented before and after each swap")
    ap.add_argument("--arenas", type=int, default=None, help=argparse.SUPPRESS)  # the child process's settings
    ap.add_argument("--trim", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.arenas is not None:
        print(" ".join(f"{v:.0f}" for v in measure(args.swaps, args.frames, args.arenas, args.trim)))
        return 0
    from clseg_core.common.allocator import ARENAS
    print(f"segmenter hot swaps (onnxruntime, 320x240): RSS [MB] after {args.frames} frames, then after each swap")
    settings = ((f"{ARENAS} malloc arena(s), freed memory released after each swap (the nodes' setting)", ARENAS, True),
                (f"{ARENAS} malloc arena(s), not released", ARENAS, False),
                ("glibc's default arenas, not released", 0, False))
    for label, arenas, trim in settings:
        r = subprocess.run([sys.executable, "-m", "benchmarks.bench_swap_memory", "--swaps", str(args.swaps),
                            "--frames", str(args.frames), "--arenas", str(arenas)] + (["--trim"] if trim else []),
                           capture_output=True, text=True)
        if r.returncode != 0:
            print(f"  {label}: failed\n{r.stderr[-2000:]}")
            return 1
        values = [float(v) for v in r.stdout.split()[-(args.swaps + 1):]]
        growth = (values[-1] - values[0]) / values[0]
        print(f"  {label}: {' '.join(f'{v:.0f}' for v in values)} (growth {growth:+.1%}; "
              f"after the first swap {(values[-1] - values[1]) / values[1]:+.1%})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
