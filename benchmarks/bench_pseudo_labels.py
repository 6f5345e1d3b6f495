"""Hindsight pseudo-label quality per map variant, same frames and same network, ROS-free.

For each room (task) of the bags: the network segments every frame, the frames are fused into a
fresh SemanticMap per (voxel size, measurement model), and every frame is ray-cast against the
final map (hindsight) as it is, with geometric segments, with the gravity prior, and with both
(clseg_core.mapping.segments). Prints one table: network Acc / mIoU, and per variant dense Acc / mIoU
(unlabelled pixels count as wrong), sparse Acc (labelled pixels only) and the labelled share; the
GT pipeline check (ground-truth labels through map + ray cast) with and without the refinement;
and the cost per frame of each step. `--refine-2d slic,flow,crf` adds the thesis' 2D refinements
(clseg_core/mapping/refine_2d.py) on top of the ray cast of the default refinement (+prior: segments and
gravity prior, the pseudo-label node's default), in trajectory order (flow pairs each frame with the one
before). Each map is read back once per `--lookup`: at the ray's hit, and at the frame's measured
points (clseg_core/mapping/raycast.py), one row each. `--sweep NAME=...` varies the map refinement's
parameters, `--sweep-2d NAME=...` the 2D refinements' (how the dense CRF's weight was chosen:
docs/pseudo_labels.md).

    ./clseg bench pseudo_labels --bag bags/report/holdout [--bag ...] [--checkpoint C]
        [--voxel-sizes 0.05,0.03] [--models kimera,confidence] [--gt-check] [--lookup raycast,measured]
        [--refine-2d crf [--sweep-2d crf_compat=3,12]]
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from clseg_core.mapping import refine_2d
from clseg_core.common.allocator import retain_freed_memory
from clseg_core.io.bag_io import read_frames
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.mapping.segments import RefineConfig, refine
from clseg_core.common.metrics import ConfusionMatrix
from clseg_core.common.nyu40 import NUM_CLASSES
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label
from clseg_tools.eval.evaluate import Scores

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT
# --lookup: (read at the measured points, ray-cast) per way of reading the map back
LOOKUPS = {"raycast": (False, True), "measured": (True, True), "measured-only": (True, False)}

def _row(sc: Scores) -> str:
    r = sc.summary()["pseudo_hindsight"]
    return (f"{100 * r['dense_acc']:.1f} / {100 * r['dense_miou']:.1f} | {100 * r['sparse_acc']:.1f} | "
            f"{100 * r['labelled_ratio']:.0f} %")


def _grid(items: list[str], config: type, ap: argparse.ArgumentParser) -> list[dict[str, Any]]:
    """Every combination of the `NAME=V1,V2,...` items (--sweep, --sweep-2d), each NAME a field of the
    dataclass `config`, its values converted to the field's type (int or float)."""
    fields = {f.name: f for f in dataclasses.fields(config)}
    grid: list[dict[str, Any]] = [{}]
    for item in items:
        name, _, values = item.partition("=")
        if name not in fields:
            ap.error(f"no {config.__name__} field {name}; fields: {', '.join(fields)}")
        convert = int if fields[name].type in (int, "int") else float
        grid = [dict(g, **{name: convert(v)}) for g in grid for v in values.split(",")]
    return grid


def _label(values: dict[str, Any]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in values.items())


def rooms(bags: list[Path]) -> dict[tuple[str, int], list]:
    out: dict[tuple[str, int], list] = defaultdict(list)
    for bag in bags:
        for bf in read_frames(bag):
            if bf.frame.labels is not None:
                out[(bag.name, bf.task_id)].append(bf.frame)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, action="append", required=True)
    ap.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    ap.add_argument("--voxel-sizes", default="0.05")
    ap.add_argument("--models", default="kimera")
    ap.add_argument("--gt-check", action="store_true", help="also push the ground truth through map + ray cast")
    ap.add_argument("--prior-strength", type=float, default=RefineConfig.prior_strength, help="of the +prior variant")
    ap.add_argument("--segment-weight", type=float, default=RefineConfig.segment_weight)
    ap.add_argument("--temper", type=float, default=RefineConfig.temper)
    ap.add_argument("--keep-share", type=float, default=RefineConfig.keep_share)
    ap.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                    help="instead of the three standard variants, the refinement with every combination of "
                         "these RefineConfig fields (repeatable), e.g. --sweep prior_strength=0,1.5,3")
    ap.add_argument("--refine-2d", default="",
                    help="comma-separated 2D refinements (slic, flow, crf; clseg_core/mapping/refine_2d.py) applied to the "
                         "ray cast of the +prior map (the pseudo-label node's default refinement), one column each; "
                         "'a+b' applies a, then b to its result")
    ap.add_argument("--sweep-2d", action="append", default=[], metavar="NAME=V1,V2,...",
                    help="each 2D refinement with every combination of these Refine2dConfig fields "
                         "(clseg_core/mapping/refine_2d.py; repeatable), one column each, e.g. --sweep-2d crf_compat=3,12")
    ap.add_argument("--lookup", default="raycast,measured",
                    help="where each pixel's label is read, one row each: 'raycast' (the ray's hit), "
                         "'measured' (the frame's measured point where it has a labelled voxel, the pseudo-label "
                         "node's default `label_at_measured_depth`), 'measured-only' (those points only, without "
                         "the ray cast: the node's `online_raycast: false`)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    retain_freed_memory()
    import torch
    torch.set_num_threads(args.threads)
    from clseg_core.learning.segmenter import Segmenter
    from clseg_tools.eval.continual import load_model
    seg = Segmenter(load_model(args.checkpoint), (240, 320), threads=args.threads)
    base = RefineConfig(prior_strength=args.prior_strength, segment_weight=args.segment_weight, temper=args.temper,
                        keep_share=args.keep_share)
    variants = {"map": None, "+segments": replace(base, prior_strength=0.0), "+prior": replace(base, segments=True)}
    if args.sweep:
        variants = {"map": None, **{_label(g): replace(base, **g) for g in _grid(args.sweep, RefineConfig, ap)}}
    specs = [m for m in args.refine_2d.split(",") if m]
    for m in specs:
        for step in m.split("+"):
            if step not in refine_2d.METHODS:
                ap.error(f"unknown 2D refinement {step}; known: {', '.join(refine_2d.METHODS)}")
    # (column name, spec, parameters) of each 2D refinement column
    methods: list[tuple[str, str, refine_2d.Refine2dConfig]] = [(m, m, refine_2d.Refine2dConfig()) for m in specs]
    if args.sweep_2d:
        grid_2d = _grid(args.sweep_2d, refine_2d.Refine2dConfig, ap)
        methods = [(f"{m}[{_label(g)}]", m, refine_2d.Refine2dConfig(**g)) for m in specs for g in grid_2d]
    on = "+prior" if "+prior" in variants else list(variants)[-1]     # the table the 2D refinements start from
    print(f"checkpoint {args.checkpoint.name}; refinement {base}")
    columns = list(variants) + [f"{on}+{name}" for name, _, _ in methods]
    lookups = [x for x in args.lookup.split(",") if x]
    if not lookups or set(lookups) - set(LOOKUPS):
        ap.error(f"--lookup takes {', '.join(LOOKUPS)}, not {args.lookup!r}")
    header = "| room | voxel | model | lookup | network Acc / mIoU | " + " | ".join(
        f"{v} dense Acc / mIoU | sparse Acc | labelled" for v in columns) + " |"
    print(header)
    print("|" + "---|" * (5 + 3 * len(columns)))
    totals: dict[tuple, Scores] = defaultdict(Scores)
    net_total = ConfusionMatrix(NUM_CLASSES)
    cost: dict[str, list[float]] = defaultdict(list)
    for (bag, task), frames in rooms([Path(b) for b in args.bag]).items():
        preds = []
        net_cm = ConfusionMatrix(NUM_CLASSES)
        for f in frames:
            t = time.perf_counter()
            labels, ids, probs = seg.predict(f.color)
            cost["network"].append((time.perf_counter() - t) * 1e3)
            preds.append((labels, ids, probs))
            net_cm.update(labels, f.labels)
            net_total.update(labels, f.labels)
        net = f"{100 * net_cm.pixel_accuracy():.1f} / {100 * net_cm.mean_iou():.1f}"
        runs = [(v, m, False) for v in args.voxel_sizes.split(",") for m in args.models.split(",")]
        if args.gt_check:
            runs += [(v, "kimera", True) for v in args.voxel_sizes.split(",")]
        for voxel, model, gt in runs:
            smap = SemanticMap(voxel_size=float(voxel), measurement_model=model, block_count=4000)
            for f, (labels, ids, probs) in zip(frames, preds):
                t = time.perf_counter()
                if gt:
                    smap.integrate(f, labels=f.labels)
                else:
                    smap.integrate(f, labels=labels if model == "kimera" else None, top_k_ids=ids, top_k_probs=probs)
                cost[f"integrate {voxel}"].append((time.perf_counter() - t) * 1e3)
            tables = {}
            for name, cfg in variants.items():
                r = None if cfg is None else refine(smap, cfg)
                tables[name] = None if r is None else r.table
                if r is not None:
                    cost[f"refine {name} {voxel} (per map)"].append(r.ms)
            depths = [f.depth_m() for f in frames]    # converted once, outside the timed reads
            for lookup in lookups:
                at_depth, cast = LOOKUPS[lookup]
                cells = []
                key = (voxel, "GT" if gt else model, lookup)
                for name, table in tables.items():
                    sc = Scores()
                    for f, depth in zip(frames, depths):
                        t = time.perf_counter()
                        res = smap.raycast(f.K, f.T_map_camera, f.width, f.height, table=table,
                                           measured_depth=depth if at_depth else None, cast=cast)
                        cost[f"raycast {voxel} {lookup}"].append((time.perf_counter() - t) * 1e3)
                        pseudo = {1: (res.labels, res.confidence)}        # scored as hindsight labels
                        sc.add(f.labels, None, pseudo)
                        totals[key + (name,)].add(f.labels, None, pseudo)
                    cells.append(_row(sc))
                for name, m, cfg_2d in methods:    # the GT check too: what the default pipeline does to it
                    sc = Scores()
                    prev: dict[str, tuple] = {}
                    for f, depth in zip(frames, depths):
                        t = time.perf_counter()
                        res, ids, probs = view_label(smap, f.K, f.T_map_camera, f.width, f.height,
                                                     table=tables.get(on), color=f.color, refine_2d_spec=m, memory=prev,
                                                     depth=depth if at_depth else None, cast=cast, refine_2d_cfg=cfg_2d)
                        cost[f"2D {name} {voxel}"].append((time.perf_counter() - t) * 1e3 - res.raycast_ms - res.lookup_ms)
                        pseudo = {1: (ids[0], probs[0])}
                        sc.add(f.labels, None, pseudo)
                        totals[key + (f"{on}+{name}",)].add(f.labels, None, pseudo)
                    cells.append(_row(sc))
                print(f"| {bag}/task {task} | {voxel} | {'GT check' if gt else model} | {lookup} | "
                      f"{'–' if gt else net} | " + " | ".join(cells) + " |", flush=True)
    print(f"| **all** | | | | {100 * net_total.pixel_accuracy():.1f} / {100 * net_total.mean_iou():.1f} | |")
    for (voxel, model, lookup, name), sc in sorted(totals.items()):
        print(f"  all rooms, {voxel} m, {model}, {lookup}, {name}: dense Acc / mIoU | sparse Acc | labelled = "
              f"{_row(sc)}")
    print("cost (ms, median / p95):")
    for k, v in cost.items():
        print(f"  {k}: {np.median(v):.1f} / {np.percentile(v, 95):.1f} (n = {len(v)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
