"""`./clseg bag info|compare|repair`: look at, compare and repair bags (no ROS graph needed)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clseg_core.io import bag_tools
from clseg_core.io.bag_io import BagError


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="clseg bag", description=__doc__)
    sub = ap.add_subparsers(dest="verb", required=True)
    p = sub.add_parser("info", help="topics, types, QoS, and message counts claimed vs readable")
    p.add_argument("bag", type=Path)
    p.add_argument("--strict", action="store_true", help="exit 1 when any claimed message cannot be read")
    p = sub.add_parser("compare", help="are the source's messages in the copy, byte for byte?")
    p.add_argument("source", type=Path)
    p.add_argument("copy", type=Path)
    p.add_argument("--topics", nargs="*", default=None)
    p = sub.add_parser("repair", help="recover an MCAP recording that was not closed")
    p.add_argument("bag", type=Path)
    p.add_argument("--out", type=Path, default=None, help="default: <bag>.repaired")
    args = ap.parse_args(argv)
    try:
        if args.verb == "info":
            summary = bag_tools.info(args.bag)
            print("\n".join(summary.lines()))
            lost = sum(t.shortfall for t in summary.topics.values())
            return 1 if summary.error or (args.strict and lost) else 0
        if args.verb == "compare":
            diff = bag_tools.compare(args.source, args.copy, args.topics)
            print(diff.summary())
            print("identical" if diff.identical else "DIFFERENT")
            return 0 if diff.identical else 1
        out, n = bag_tools.repair(args.bag, args.out)
        print(f"recovered {n} messages into {out}")
        return 0
    except BagError as exc:
        print(f"[bag] error: {exc}", file=sys.stderr)
        return 1
