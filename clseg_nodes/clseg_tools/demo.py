"""`./clseg demo`: the main job on the embedded default.

Generates the bundled sample on first use (bags/sample, synthetic rooms with exact labels), then
runs the whole self-supervised loop through the real node graph on the sample's two target scenes,
starting from the shipped pre-trained checkpoint: segmentation -> map -> hindsight pseudo labels ->
replay trainer (P-10 buffer with the pre-training task's ground truth) -> new weights swapped into
the segmentation node before the next scene. It prints the before/after table (pre-trained vs
pseudo label vs adapted network per scene, and the forgetting on the pre-training scenes) and the
accuracy matrix; everything is in runs/demo-<time>/. Extra arguments go to `./clseg eval`
(e.g. `--tracks self_supervised,supervised --replay both --joint` for the full comparison).
"""
from __future__ import annotations

import sys
import time

from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.sim.sample import ensure_sample
from clseg_tools.eval import cli as eval_cli
from clseg_core.common.paths import ROOT

CHECKPOINT = SHIPPED_CHECKPOINT


def demo(argv: list[str]) -> int:
    if "-h" in argv or "--help" in argv:
        print(__doc__.strip() + "\n\nExtra arguments: see `./clseg eval -h`.")
        return 0
    if not CHECKPOINT.is_file():
        print(f"[demo] error: the shipped checkpoint {CHECKPOINT} is missing; reproduce it with the command in the "
              "README (section 'The shipped checkpoint')", file=sys.stderr)
        return 1
    bags = ensure_sample(ROOT / "bags" / "sample", log=lambda m: print(f"[demo] {m}"))
    out = ROOT / "runs" / time.strftime("demo-%Y%m%d-%H%M%S")
    print(f"[demo] adapting to {bags['target']} (two target scenes with a domain shift from the pre-training "
          f"styles) through player -> segmentation -> pose_intake -> mapper -> pseudo_labels -> trainer -> "
          f"segmentation; output in {out}")
    t0 = time.monotonic()
    args = ["--bag", str(bags["target"]), "--pretrain-bag", str(bags["source"]), "--out", str(out)]
    if "--tracks" not in argv:
        args += ["--tracks", "self_supervised"]
    code = eval_cli.main(args + argv)
    if code == 0:
        print(f"[demo] done in {(time.monotonic() - t0) / 60:.1f} min; report {out / 'report.md'}")
    return code


if __name__ == "__main__":
    sys.exit(demo(sys.argv[1:]))
