"""`./clseg demo`: the main job on the embedded default.

Generates the bundled sample on first use (bags/sample, synthetic rooms with exact labels), then
runs the bag-in / bag-out evaluation of the real node graph on the sample's target scenes with the
shipped pre-trained checkpoint: network predictions vs the pseudo labels ray-cast from the
semantic map (online and hindsight), per target scene. The replay trainer that closes the loop
(retraining on the pseudo labels) is not implemented in this version, and the demo says so.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from clseg_core.sample import ensure_sample
from clseg_tools import evaluate

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[2]))
CHECKPOINT = ROOT / "models" / "fast_scnn_synth_source.safetensors"


def demo(argv: list[str]) -> int:
    if not CHECKPOINT.is_file():
        print(f"[demo] error: the shipped checkpoint {CHECKPOINT} is missing; reproduce it with the command in the "
              "README (section 'The shipped checkpoint')", file=sys.stderr)
        return 1
    bags = ensure_sample(ROOT / "bags" / "sample", log=lambda m: print(f"[demo] {m}"))
    out = ROOT / "runs" / time.strftime("demo-%Y%m%d-%H%M%S")
    print(f"[demo] evaluating {bags['target']} (target scenes: a domain shift from the pre-training styles) "
          f"through player -> segmentation -> pose_intake -> mapper -> pseudo_labels -> recorder; output in {out}")
    code = evaluate.main(["--bag", str(bags["target"]), "--out", str(out), *argv])
    if code == 0:
        print("[demo] not in this version: the replay trainer that retrains the network on these pseudo labels "
              "(so the adapted network's accuracy is not measured here).")
    return code


if __name__ == "__main__":
    sys.exit(demo(sys.argv[1:]))
