"""`./clseg sheet BAG [BAG ...] --out sheet.png`: a contact sheet PNG of a few frames of each bag,
one row per frame: color | depth (turbo colour map, holes black) | ground-truth labels (NYU40
palette; grey when the bag has none)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from clseg_core.io.bag_io import BagError, open_reader, read_frames
from clseg_core.common.nyu40 import colorize

CELL_W, CELL_H, HEAD = 256, 192, 22


def depth_image(depth_m: np.ndarray, max_m: float = 6.0) -> np.ndarray:
    d = np.clip(depth_m / max_m, 0, 1)
    rgb = cv2.applyColorMap((d * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    rgb[depth_m <= 0] = 0
    return rgb


def _cell(img: np.ndarray, text: str) -> np.ndarray:
    cell = cv2.resize(img, (CELL_W, CELL_H), interpolation=cv2.INTER_NEAREST if img.dtype == np.uint8 else cv2.INTER_AREA)
    out = np.full((CELL_H + HEAD, CELL_W, 3), 255, np.uint8)
    out[HEAD:] = cell
    cv2.putText(out, text[:40], (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def contact_sheet(bags: list[Path], frames_per_bag: int = 4) -> np.ndarray:
    rows = []
    for bag in bags:
        with open_reader(bag) as reader:
            n = reader.expected.get("/camera/color/camera_info", 0)
        if n == 0:
            raise BagError(f"bag {bag} has no frames in the standard layout")
        picks = set(np.linspace(0, n - 1, min(frames_per_bag, n)).round().astype(int).tolist())
        for i, bf in enumerate(read_frames(bag)):
            if i > max(picks):
                break
            if i not in picks:
                continue
            f = bf.frame
            name = f"{bag.name} #{bf.frame_index} task {bf.task_id} {'test' if bf.split else 'train'}"
            labels = colorize(f.labels) if f.labels is not None else np.full_like(f.color, 128)
            rows.append(np.hstack([_cell(f.color, name), _cell(depth_image(f.depth_m()), "depth (0-6 m)"),
                                   _cell(labels, "labels" if f.labels is not None else "no labels")]))
    return np.vstack(rows)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="clseg sheet", description=__doc__)
    ap.add_argument("bags", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=4, help="frames per bag")
    args = ap.parse_args(argv)
    try:
        sheet = contact_sheet(args.bags, args.frames)
    except BagError as exc:
        print(f"[sheet] error: {exc}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), sheet[..., ::-1])
    print(f"[sheet] wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0
