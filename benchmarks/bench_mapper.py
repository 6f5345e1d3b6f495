"""Mapper benchmark: SemanticMap integration and ray-cast time per frame on one CPU core, memory,
and how well the ray-cast depth matches the measured depth.

Data: the real 7-Scenes seq-a frames (../shared/data; skipped with a message when missing) and a
synthetic room from clseg_core.sim.synth (when importable), at 320x240 (frames resized, K scaled) and
640x480. 7-Scenes has no labels: its class update uses a deterministic stand-in, the depth band
label 1 + (depth_mm // 250) % 40, which exercises the same code and cost as a network's labels.
The synthetic room has exact labels: it also reports the GT pipeline-check accuracy (thesis 4.4.2).

Timing: wall-clock ms per frame, each frame's integration (on a fresh map each repetition) and
ray cast repeated --repeats times and the fastest kept -- the machine is shared and the minimum
removes other processes' load spikes; median and p95 over frames. The process pins itself to one
core (--cpu) before numpy / Open3D / torch start: TBB sizes its pool from the affinity mask.

    python -m benchmarks.bench_mapper [--frames N] [--sizes 320x240,640x480] [--repeats 3] [--sweep]
    ./clseg bench mapper [same options]
"""
from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # pin before any thread pool exists (Open3D's TBB ignores OMP_NUM_THREADS)
    _cpu = int(sys.argv[sys.argv.index("--cpu") + 1]) if "--cpu" in sys.argv else 0
    os.sched_setaffinity(0, {_cpu})

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.common.frames import SensorFrame
from clseg_core.mapping.camera import rigid_inverse
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.common.paths import ROOT

SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes-kinect" / "seq-a"


@dataclass
class Dataset:
    name: str
    frames: list[SensorFrame]
    labels: Sequence[np.ndarray | None]
    has_gt: bool


def depth_band_labels(depth_mm: np.ndarray) -> np.ndarray:
    """Deterministic stand-in labels for unlabelled data: 25 cm depth bands cycling over 1..40."""
    lab = (1 + (depth_mm.astype(np.int64) // 250) % 40).astype(np.uint8)
    lab[depth_mm == 0] = 0
    return lab


def load_seven_scenes(width: int, height: int, n: int | None) -> Dataset | None:
    if not SEVEN_SCENES.is_dir():
        print(f"[7-Scenes] skipped: {SEVEN_SCENES} not found")
        return None
    from clseg_core.io.converters import seven_scenes
    frames, labels = [], []
    for f in seven_scenes(SEVEN_SCENES):
        s = width / f.width
        depth = cv2.resize(f.depth, (width, height), interpolation=cv2.INTER_NEAREST) if s != 1 else f.depth
        color = cv2.resize(f.color, (width, height), interpolation=cv2.INTER_AREA) if s != 1 else f.color
        K = f.K.copy()
        K[:2] *= s
        frames.append(SensorFrame(f.stamp_ns, color, depth, K, f.T_map_camera))
        labels.append(depth_band_labels(depth))
        if n and len(frames) >= n:
            break
    return Dataset(f"7-Scenes seq-a {width}x{height}", frames, labels, has_gt=False)


def load_synth(width: int, height: int, n: int | None) -> Dataset | None:
    try:
        from clseg_core.sim.synth import generate_scene
    except ImportError as exc:
        print(f"[synthetic] skipped: clseg_core.sim.synth not importable ({exc})")
        return None
    frames = list(generate_scene("source_a", 0, n or 50, width, height))
    return Dataset(f"synthetic room source_a/0 {width}x{height}", frames, [f.labels for f in frames], has_gt=True)


def stats_line(values: list[float]) -> str:
    a = np.asarray(values)
    return f"median {np.median(a):6.1f}  p95 {np.percentile(a, 95):6.1f}"


def run(ds: Dataset, params: dict, repeats: int, stride: int = 1) -> dict:
    """Integrate all frames (repeats fresh maps), then ray-cast every frame from its pose (repeats
    times). Per frame the fastest wall time is kept (and, separately, the least CPU time)."""
    int_runs, rc_runs = [], []                 # per repetition, per frame: timings
    m = None
    for _ in range(repeats):
        m = SemanticMap(**params)
        rows = []
        for f, lab in zip(ds.frames, ds.labels):
            c0 = time.process_time()
            st = m.integrate(f, labels=lab)
            rows.append((st, st.total_ms, (time.process_time() - c0) * 1e3))
        int_runs.append(rows)
    diffs, correct, hits, gt_px = [], 0, 0, 0
    for rep in range(repeats):
        assert m is not None                   # made by the first loop (as many repetitions)
        rc_rows = []
        for f, lab in zip(ds.frames, ds.labels):
            c0, w0 = time.process_time(), time.perf_counter()
            r = m.raycast(f.K, f.T_map_camera, f.width, f.height, stride=stride)
            rc_rows.append((r.raycast_ms, r.lookup_ms, (time.perf_counter() - w0) * 1e3,
                            (time.process_time() - c0) * 1e3))
            if rep == 0:                       # quality figures: the result is the same every repetition
                d = f.depth_m()
                both = r.hit_mask & (d > 0)
                diffs.append(np.abs(r.depth[both] - d[both]))
                if ds.has_gt and lab is not None:     # has_gt: every frame has its labels
                    ok = r.hit_mask & (lab > 0)
                    correct += int((r.labels[ok] == lab[ok]).sum())
                    hits += int(ok.sum())
                    gt_px += int((lab > 0).sum())
        rc_runs.append(rc_rows)
    best_int = [min(per_frame, key=lambda x: x[1]) for per_frame in zip(*int_runs)]
    best_rc = [min(per_frame, key=lambda x: x[2]) for per_frame in zip(*rc_runs)]
    int_cpu = [min(x[2] for x in per_frame) for per_frame in zip(*int_runs)]
    rc_cpu = [min(x[3] for x in per_frame) for per_frame in zip(*rc_runs)]
    out = dict(map=m, int_total=[b[1] for b in best_int], int_geo=[b[0].geometry_ms for b in best_int],
               int_class=[b[0].class_ms for b in best_int], int_cpu=int_cpu,
               rc_total=[b[2] for b in best_rc], rc_o3d=[b[0] for b in best_rc],
               rc_lookup=[b[1] for b in best_rc], rc_cpu=rc_cpu,
               depth_diff=float(np.median(np.concatenate(diffs))) if diffs else float("nan"),
               r_sub=best_int[-1][0].r_sub,
               accuracy=correct / hits if hits else None, hit_fraction=hits / gt_px if gt_px else None)
    return out


def report(ds: Dataset, res: dict) -> None:
    m: SemanticMap = res["map"]
    st = m.stats()
    print(f"\n== {ds.name}: {len(ds.frames)} frames, voxel {m.voxel_size * 100:.0f} cm, block resolution "
          f"{m.block_resolution}, truncation {m.truncation:g} voxels, r_sub {res['r_sub']}, "
          f"{m.num_classes - 1} classes + unlabeled, model {m.measurement_model}")
    if not ds.has_gt:
        print("   labels: no ground truth in 7-Scenes -> deterministic depth-band labels 1 + (depth_mm // 250) % 40")
    print(f"   integrate ms/frame   total    {stats_line(res['int_total'])}   (CPU {np.median(res['int_cpu']):.1f})")
    print(f"     geometry (Open3D)           {stats_line(res['int_geo'])}")
    print(f"     class update                {stats_line(res['int_class'])}")
    print(f"   ray cast ms/frame    total    {stats_line(res['rc_total'])}   (CPU {np.median(res['rc_cpu']):.1f})")
    print(f"     Open3D ray_cast             {stats_line(res['rc_o3d'])}")
    print(f"     label lookup                {stats_line(res['rc_lookup'])}")
    print(f"   map: {st.blocks} blocks, {st.voxels} voxels, {st.labeled_voxels} labelled; memory in use "
          f"{st.total_bytes / 2**20:.1f} MiB = {st.bytes_per_voxel:.1f} B/voxel "
          f"({st.geometry_bytes_per_voxel} B geometry per voxel + {st.bytes_per_labeled_voxel} B per labelled voxel); "
          f"reserved {st.reserved_bytes / 2**20:.1f} MiB")
    print(f"   median |ray-cast depth - measured depth| (own pose, both valid): {res['depth_diff'] * 1000:.1f} mm")
    if res["accuracy"] is not None:
        print(f"   GT pipeline check: accuracy {res['accuracy'] * 100:.1f} % over ray-cast hits, "
              f"{res['hit_fraction'] * 100:.1f} % of labelled pixels hit")


def open3d_output_options(ds: Dataset, m: SemanticMap, repeats: int) -> None:
    """Open3D ray_cast alone on the finished map: which outputs cost what; the two map tweaks."""
    import open3d.core as o3c
    keys = m.grid.active_keys()
    f0 = ds.frames[0]
    m.grid.ensure_fragments(int(keys.shape[0]), f0.width, f0.height)

    def timed(attrs: list[str], shift: bool = True) -> tuple[float, float]:
        ts, diffs = [], []
        for f in ds.frames:
            T = f.T_map_camera.copy()
            if shift:
                T[:3, 3] += 0.5 * m.voxel_size
            args = (keys, o3c.Tensor(f.K), o3c.Tensor(rigid_inverse(T)), f.width, f.height, attrs, 1.0,  # type: ignore[call-overload]  # open3d stub omits the dtype, device defaults
                    m.depth_min, m.depth_max, m.weight_threshold, m.truncation, m.range_map_down_factor)
            best = None
            for _ in range(repeats):
                t0 = time.perf_counter()
                out = m.grid.vbg.ray_cast(*args)
                dt = (time.perf_counter() - t0) * 1e3
                best = dt if best is None else min(best, dt)
            assert best is not None            # repeats >= 1
            ts.append(best)
            if "depth" in attrs:
                rd, d = out["depth"].numpy()[..., 0], f.depth_m()
                both = (rd > 0) & (d > 0)
                diffs.append(np.abs(rd[both] - d[both]))
        dd = float(np.median(np.concatenate(diffs))) * 1000 if diffs else float("nan")
        return float(np.median(ts)), dd

    print(f"\n   Open3D ray_cast alone on this map ({ds.name}), median ms/frame:")
    for attrs in (["depth"], ["vertex"], ["depth", "index", "interp_ratio"], ["depth", "normal"]):
        t, dd = timed(attrs)
        print(f"     outputs {'+'.join(attrs):28s} {t:6.1f} ms" + (f"   depth diff {dd:.1f} mm" if dd == dd else ""))
    t, dd = timed(["depth"], shift=False)
    print(f"     depth, camera NOT shifted by +half a voxel {t:6.1f} ms   depth diff {dd:.1f} mm "
          f"(Open3D samples the TSDF at floor(), the shift makes it round())")
    tsdf, weight = m.grid.attr("tsdf"), m.grid.attr("weight")
    unobserved = weight == 0
    tsdf[unobserved] = 0.0                                 # Open3D's own initial state
    t, dd = timed(["depth"])
    tsdf[unobserved] = 1.0
    print(f"     depth, unobserved voxels tsdf 0 (Open3D default; we use +1) {t:6.1f} ms   depth diff {dd:.1f} mm")


def sweep(ds: Dataset, base: dict, repeats: int) -> None:
    variants: list[tuple[str, dict[str, Any], int]] = [   # (name, SemanticMap parameters, ray-cast stride)
        ("default", {}, 1),
        ("block_resolution 16", {"block_resolution": 16}, 1),
        ("block_resolution 4", {"block_resolution": 4}, 1),
        ("truncation 6 voxels", {"truncation": 6.0}, 1),
        ("truncation 8 voxels", {"truncation": 8.0}, 1),
        ("weight_threshold 3", {"weight_threshold": 3.0}, 1),
        ("range_map_down_factor 2", {"range_map_down_factor": 2}, 1),
        ("range_map_down_factor 16", {"range_map_down_factor": 16}, 1),
        ("depth_max 3.5 m", {"depth_max": 3.5}, 1),
        ("label_band 0 (surface voxel only)", {"label_band": 0}, 1),
        ("label_band 2", {"label_band": 2}, 1),
        ("ray-cast stride 2 (1 ray per 2x2 px)", {}, 2),
    ]
    print(f"\n== option sweep on {ds.name} (median ms/frame, best of {repeats}):")
    print(f"   {'option':36s} {'integ':>6s} {'geo':>5s} {'class':>5s} {'raycast':>7s} {'o3d':>5s} {'lookup':>6s}"
          f" {'depth diff':>10s} {'blocks':>6s}" + ("  accuracy  hit%" if ds.has_gt else "  labelled%"))
    for name, over, stride in variants:
        r = run(ds, dict(base, **over), repeats, stride)
        m: SemanticMap = r["map"]
        lab = ""
        if ds.has_gt:
            lab = f"  {r['accuracy'] * 100:7.1f}  {r['hit_fraction'] * 100:5.1f}"
        else:
            hit = labelled = 0
            for f in ds.frames[::5]:
                rr = m.raycast(f.K, f.T_map_camera, f.width, f.height, stride=stride)
                hit += int(rr.hit_mask.sum())
                labelled += int((rr.labels > 0).sum())
            lab = f"  {labelled / max(hit, 1) * 100:9.1f}"
        print(f"   {name:36s} {np.median(r['int_total']):6.1f} {np.median(r['int_geo']):5.1f} "
              f"{np.median(r['int_class']):5.1f} {np.median(r['rc_total']):7.1f} {np.median(r['rc_o3d']):5.1f} "
              f"{np.median(r['rc_lookup']):6.1f} {r['depth_diff'] * 1000:8.1f}mm {m.block_count:6d}" + lab)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=None, help="frames per dataset (default: all 50)")
    ap.add_argument("--sizes", default="320x240,640x480", help="comma-separated WxH")
    ap.add_argument("--repeats", type=int, default=3, help="repetitions per frame, fastest kept")
    ap.add_argument("--voxel", type=float, default=0.05)
    ap.add_argument("--block-resolution", type=int, default=None, help="default: SemanticMap's")
    ap.add_argument("--sweep", action="store_true", help="also try ray-cast / map options at the first size")
    ap.add_argument("--no-7scenes", action="store_true")
    ap.add_argument("--no-synth", action="store_true")
    ap.add_argument("--cpu", type=int, default=0, help="core to pin to (done before imports)")
    ap.add_argument("--no-malloc-tuning", action="store_true",
                    help="leave glibc's default of unmapping freed >128 KB blocks (costs ~2 ms per ray cast)")
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    if not args.no_malloc_tuning:
        retain_freed_memory()  # as in every node process
    print(f"bench_mapper: pinned to CPU {sorted(os.sched_getaffinity(0))}, torch threads {torch.get_num_threads()}, "
          f"freed memory kept (retain_freed_memory) {not args.no_malloc_tuning}; wall ms, best of {args.repeats} per frame;"
          f"\n  targets at 320x240: integrate < 15 ms, "
          f"ray cast + lookup < 25 ms")
    base = {"voxel_size": args.voxel}
    if args.block_resolution:
        base["block_resolution"] = args.block_resolution
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    for si, (w, h) in enumerate(sizes):
        datasets = []
        if not args.no_7scenes:
            datasets.append(load_seven_scenes(w, h, args.frames))
        if not args.no_synth:
            datasets.append(load_synth(w, h, args.frames))
        for ds in datasets:
            if ds is None:
                continue
            res = run(ds, base, args.repeats)
            report(ds, res)
            if args.sweep and si == 0:
                open3d_output_options(ds, res["map"], args.repeats)
        if args.sweep and si == 0:
            for ds in datasets:
                if ds is not None:
                    sweep(ds, base, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
