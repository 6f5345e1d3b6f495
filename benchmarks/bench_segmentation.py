"""Segmentation benchmark: torch vs onnxruntime on one CPU thread, 240x320 and 480x640.

For each size and backend it times (a) the bare network forward pass (normalised input ->
41-channel logits at the input size) and (b) the full `predict` (uint8 image -> labels, top-k ids
and probabilities), and prints median and p95 latency in ms and frames/s. Weights are random
(timing does not depend on them).

    python -m benchmarks.bench_segmentation [--runs 30] [--warmup 3] [--k 3] [--threads 1]
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _time(fn: Callable[[], object], runs: int, warmup: int) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1000.0)
    samples.sort()
    p95 = samples[min(len(samples) - 1, int(round(0.95 * (len(samples) - 1))))]
    return statistics.median(samples), p95


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--sizes", default="240x320,480x640", help="comma-separated HxW list")
    args = p.parse_args(argv)

    import onnxruntime as ort
    import torch

    from clseg_core.common.allocator import retain_freed_memory
    retain_freed_memory()  # as in every node process (clseg_core.common.allocator)

    from clseg_core.learning.fast_scnn import build_model, parameter_count
    from clseg_core.learning.segmenter import OnnxSegmenter, Segmenter, export_onnx

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model(41).eval()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    print(f"Fast-SCNN, {parameter_count(model):,} parameters; torch {torch.__version__} "
          f"({torch.get_num_threads()} thread(s)), onnxruntime {ort.__version__} "
          f"(intra_op_num_threads={args.threads}); {args.runs} runs after {args.warmup} warm-up; k={args.k}")
    print(f"{'size':>9} {'backend':>12} {'stage':>8} {'median ms':>10} {'p95 ms':>8} {'fps':>7}")
    rng = np.random.default_rng(0)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = args.threads
    opts.inter_op_num_threads = 1
    with tempfile.TemporaryDirectory(prefix="clseg-bench-seg-") as tmp:
        for h, w in sizes:
            image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            x = torch.randn(1, 3, h, w)
            # bare network, both backends
            onnx_path = Path(tmp) / f"net_{h}x{w}.onnx"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                torch.onnx.export(copy.deepcopy(model), (x,), str(onnx_path), dynamo=False, opset_version=17,
                                  input_names=["x"], output_names=["logits"])
            session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
            xn = x.numpy()

            def torch_forward() -> object:
                with torch.inference_mode():
                    return model(x)

            rows = [("torch", "forward", torch_forward),
                    ("onnxruntime", "forward", lambda: session.run(None, {"x": xn}))]
            seg = Segmenter(model, input_size=None, threads=args.threads, k=args.k)
            oseg = OnnxSegmenter(export_onnx(model, Path(tmp) / f"seg_{h}x{w}.onnx", (h, w), k=args.k), args.threads)
            rows += [("torch", "predict", lambda: seg.predict(image)),
                     ("onnxruntime", "predict", lambda: oseg.predict(image))]
            for backend, stage, fn in rows:
                med, p95 = _time(fn, args.runs, args.warmup)
                print(f"{f'{h}x{w}':>9} {backend:>12} {stage:>8} {med:10.1f} {p95:8.1f} {1000.0 / med:7.1f}")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
