"""`./clseg synth --scene STYLE:SEED[:FRAMES] [--scene ...] --out BAG`: synthetic rooms with exact
NYU40 labels, rendered on the CPU, written as a standard bag; each --scene is one task.
`./clseg synth --sample` generates the bundled sample under bags/sample/.
`./clseg synth --pretrain-bank OUT` generates the domain-randomised pre-training bank
(clseg_core.sim.pretrain_bank), `./clseg synth --report-sets OUT` the report-only held-out rooms and
`./clseg synth --adapt-sets OUT` the rooms the adaptation loop is tuned and reported on.
Styles: the named ones, random_<k> (domain-randomised) and holdout_* (report only)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clseg_core.io.bag_io import BagError
from clseg_core.sim.sample import SceneSpec, ensure_sample, synth_scenes
from clseg_core.io.converters import ConversionError, write_scenes
from clseg_core.common.paths import ROOT



def parse_scene(text: str, task_id: int) -> SceneSpec:
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--scene {text}: expected STYLE:SEED or STYLE:SEED:FRAMES")
    return SceneSpec(parts[0], int(parts[1]), int(parts[2]) if len(parts) == 3 else 200, task_id)


def _known_style(name: str) -> bool:
    from clseg_core.sim.styles import get_style
    try:
        get_style(name)
    except KeyError:
        return False
    return True


def main(argv: list[str]) -> int:
    from clseg_core.sim.styles import STYLES
    ap = argparse.ArgumentParser(prog="clseg synth", description=__doc__)
    ap.add_argument("--scene", action="append", default=[], help=f"STYLE:SEED[:FRAMES]; styles: {', '.join(STYLES)}")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--size", default="320x240", help="WIDTHxHEIGHT")
    ap.add_argument("--first-task", type=int, default=1)
    ap.add_argument("--sample", action="store_true", help="generate the bundled sample (bags/sample)")
    ap.add_argument("--pretrain-bank", type=Path, metavar="OUT",
                    help="generate the domain-randomised pre-training bank in OUT (see clseg_core.sim.pretrain_bank)")
    ap.add_argument("--rooms", type=int, default=60, help="bank: rooms (default 60)")
    ap.add_argument("--frames-per-room", type=int, default=60, help="bank: frames per room (default 60)")
    ap.add_argument("--val-rooms", type=int, default=6, help="bank: validation rooms of the rooms (default 6)")
    ap.add_argument("--workers", type=int, default=2, help="bank: render processes (default 2)")
    ap.add_argument("--family", choices=("random", "random2"), default="random",
                    help="bank: random (the shipped checkpoint's rooms: box floor plans, matte) or random2 "
                         "(the same appearance plus L-shaped / two-room / sloped floor plans and gloss)")
    ap.add_argument("--report-sets", type=Path, metavar="OUT",
                    help="generate the report-only held-out and full-shift rooms in OUT")
    ap.add_argument("--adapt-sets", type=Path, metavar="OUT",
                    help="generate the adaptation rooms (tune / holdout / full_shift, 200 frames each, 80 %% "
                         "trained on) in OUT, for `./clseg bench adapt` and `./clseg eval`")
    args = ap.parse_args(argv)
    if args.pretrain_bank or args.report_sets or args.adapt_sets:
        from clseg_core.sim.pretrain_bank import ensure_adapt_sets, ensure_bank, ensure_report_sets
        say = lambda m: print(f"[synth] {m}", flush=True)  # noqa: E731
        try:
            if args.pretrain_bank:
                for bag in ensure_bank(args.pretrain_bank, args.rooms, args.frames_per_room, args.val_rooms,
                                       args.workers, log=say, family=args.family):
                    print(f"[synth] bank bag: {bag}")
            if args.report_sets:
                for name, bag in ensure_report_sets(args.report_sets, log=say).items():
                    print(f"[synth] report set {name}: {bag}")
            if args.adapt_sets:
                for name, bag in ensure_adapt_sets(args.adapt_sets, log=say).items():
                    print(f"[synth] adaptation set {name}: {bag}")
        except (BagError, ConversionError, ValueError) as exc:
            print(f"[synth] error: {exc}", file=sys.stderr)
            return 1
        return 0
    if args.sample:
        for name, path in ensure_sample(ROOT / "bags" / "sample", log=lambda m: print(f"[synth] {m}")).items():
            print(f"[synth] {name}: {path}")
        return 0
    if not args.scene or not args.out:
        ap.error("give --scene (one or more) and --out, or --sample")
    specs = [parse_scene(s, args.first_task + i) for i, s in enumerate(args.scene)]
    unknown = [s.style for s in specs if not _known_style(s.style)]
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
