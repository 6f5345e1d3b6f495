"""`./clseg synth --scene STYLE:SEED[:FRAMES] [--scene ...] --out BAG`: synthetic rooms with exact
NYU40 labels, rendered on the CPU, written as a standard bag; each --scene is one task.
`./clseg synth --sample` generates the bundled sample under bags/sample/."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from clseg_core.bag_io import BagError
from clseg_core.sample import SceneSpec, ensure_sample, synth_scenes
from clseg_core.converters import ConversionError, write_scenes

ROOT = Path(os.environ.get("CLSEG_ROOT", Path(__file__).resolve().parents[2]))


def parse_scene(text: str, task_id: int) -> SceneSpec:
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--scene {text}: expected STYLE:SEED or STYLE:SEED:FRAMES")
    return SceneSpec(parts[0], int(parts[1]), int(parts[2]) if len(parts) == 3 else 200, task_id)


def main(argv: list[str]) -> int:
    from clseg_core.synth import STYLES
    ap = argparse.ArgumentParser(prog="clseg synth", description=__doc__)
    ap.add_argument("--scene", action="append", default=[], help=f"STYLE:SEED[:FRAMES]; styles: {', '.join(STYLES)}")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--size", default="320x240", help="WIDTHxHEIGHT")
    ap.add_argument("--first-task", type=int, default=1)
    ap.add_argument("--sample", action="store_true", help="generate the bundled sample (bags/sample)")
    args = ap.parse_args(argv)
    if args.sample:
        for name, path in ensure_sample(ROOT / "bags" / "sample", log=lambda m: print(f"[synth] {m}")).items():
            print(f"[synth] {name}: {path}")
        return 0
    if not args.scene or not args.out:
        ap.error("give --scene (one or more) and --out, or --sample")
    specs = [parse_scene(s, args.first_task + i) for i, s in enumerate(args.scene)]
    unknown = [s.style for s in specs if s.style not in STYLES]
    if unknown:
        ap.error(f"unknown styles {unknown}; available: {', '.join(STYLES)}")
    width, height = (int(v) for v in args.size.lower().split("x"))
    try:
        write_scenes(args.out, synth_scenes(specs, width, height), log=lambda m: print(f"[synth] {m}"))
    except (BagError, ConversionError) as exc:
        print(f"[synth] error: {exc}", file=sys.stderr)
        return 1
    print(f"[synth] wrote {args.out}")
    return 0
