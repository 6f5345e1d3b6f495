"""`./clseg convert FORMAT SRC [SRC ...] --out BAG`: dataset layouts -> a standard clseg bag.

Several SRC folders become consecutive tasks of one bag (task ids from --first-task), each split
80/20 into training and test frames.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path

from clseg_core.io import converters as cv
from clseg_core.io.bag_io import BagError
from clseg_core.common.frames import SensorFrame

SOURCES: dict[str, Callable[..., Iterator[SensorFrame]]] = {
    "7scenes": cv.seven_scenes, "tum": cv.tum, "scannet": cv.scannet_export, "sens": cv.scannet_sens,
    "driver": cv.driver_bag}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="clseg convert", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("format", choices=sorted(SOURCES))
    ap.add_argument("src", nargs="+", type=Path, help="sequence / scene folder(s), or .sens files")
    ap.add_argument("--out", type=Path, required=True, help="output bag directory (must not exist)")
    ap.add_argument("--every", type=int, default=None,
                    help="keep every N-th frame (default 10 for scannet/sens as in the thesis, else 1)")
    ap.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    ap.add_argument("--color", choices=["raw", "jpeg"], default="raw", help="Image rgb8 or CompressedImage jpeg")
    ap.add_argument("--profile", type=Path, default=None,
                    help="driver format: topic/frame profile, e.g. params/drivers/realsense.yaml")
    ap.add_argument("--first-task", type=int, default=1, help="task id of the first scene (0 = pre-training)")
    ap.add_argument("--train-fraction", type=float, default=0.8)
    args = ap.parse_args(argv)
    every = args.every or (10 if args.format in ("scannet", "sens") else 1)
    stats = [cv.ConversionStats() for _ in args.src]
    extra = {}
    if args.format == "driver":
        if args.profile is None:
            ap.error("the driver format needs --profile (see params/drivers/)")
        try:
            extra["profile"] = cv.load_driver_profile(args.profile)
        except cv.ConversionError as exc:
            print(f"[convert] error: {exc}", file=sys.stderr)
            return 1
    scenes = []
    for i, src in enumerate(args.src):
        fn = partial(SOURCES[args.format], src, every=every, **extra)
        # Counting pass without stats, writing pass with them.
        scenes.append(cv.Scene(name=src.resolve().name, task_id=args.first_task + i,
                               frames=_counting(fn, stats[i])))
    try:
        out = cv.write_scenes(args.out, scenes, train_fraction=args.train_fraction, storage=args.storage,
                              color_format=args.color, log=lambda m: print(f"[convert] {m}"))
    except (cv.ConversionError, BagError) as exc:
        print(f"[convert] error: {exc}", file=sys.stderr)
        for note in getattr(exc, "__notes__", []):
            print(f"[convert] {note}", file=sys.stderr)
        return 1
    for src, st in zip(args.src, stats):
        if st.skipped_invalid_pose:
            print(f"[convert] {src.name}: skipped {st.skipped_invalid_pose} frames without a valid pose")
    print(f"[convert] wrote {out}")
    return 0


def _counting(fn, stats: cv.ConversionStats):
    calls = {"n": 0}

    def frames():
        calls["n"] += 1
        return fn(stats=stats if calls["n"] == 2 else None)
    return frames
