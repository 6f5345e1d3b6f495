"""Odometry benchmark: how far the RGB-D odometry fallback (clseg_core/sensing/odometry.py) drifts from
the recorded poses, and what it costs per frame on one CPU core.

Data: the real 7-Scenes seq-a and seq-b frames (../shared/data; skipped with a message when
missing; seq-b keeps every second frame, so it moves twice as far per frame) and a synthetic room
from clseg_core.sim.synth, at each --sizes entry (frames resized, K scaled). Both trajectories are
expressed relative to their first frame; the error of frame i is the distance between its estimated
and its recorded camera position. Lost frames keep the last good pose (and count as errors).

    ./clseg bench odometry [--sizes 320x240,640x480] [--frames 50] [--voxel 0.02] [--steps 1,3]

Each sequence is also run on every --steps-th frame (three times the motion between frames, real
frames), and each with the first tracker (full size, no colour features), the default with every frame
fused, the default without its constant-velocity guess (the previous default), and the default (half
size; while the motion is large, the last step repeated as the first guess, ORB + PnP initialisation
when that fails; fused after 1 cm / 1 degree of motion), in one run.
"""
from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # one core, before any thread pool exists (as bench_mapper)
    os.sched_setaffinity(0, {0})

import argparse

import cv2
import numpy as np

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.common.frames import SensorFrame
from clseg_core.common.paths import ROOT

SEVEN_SCENES = ROOT.parent / "shared" / "data" / "7scenes-kinect"


def resized(frames: list[SensorFrame], width: int, height: int) -> list[SensorFrame]:
    out = []
    for f in frames:
        s = width / f.width
        depth = cv2.resize(f.depth, (width, height), interpolation=cv2.INTER_NEAREST) if s != 1 else f.depth
        K = f.K.copy()
        K[:2] *= s
        color = cv2.resize(f.color, (width, height), interpolation=cv2.INTER_AREA) if s != 1 else f.color
        out.append(SensorFrame(f.stamp_ns, color, depth, K, f.T_map_camera))
    return out


def sequences(n: int) -> dict[str, list[SensorFrame]]:
    seqs: dict[str, list[SensorFrame]] = {}
    if SEVEN_SCENES.is_dir():
        from clseg_core.io.converters import seven_scenes
        for name in ("seq-a", "seq-b"):
            if (SEVEN_SCENES / name).is_dir():
                seqs[f"7-Scenes {name}"] = list(seven_scenes(SEVEN_SCENES / name))[:n]
    else:
        print(f"[7-Scenes] skipped: {SEVEN_SCENES} not found")
    from clseg_core.sim.synth import generate_scene
    seqs["synthetic room source_a/0"] = list(generate_scene("source_a", 0, n, 640, 480))
    return seqs


# Variants compared in one run: the first tracker (full size, no features), the default with every frame
# fused, the default without its constant-velocity guess for large motion (the previous default), and the
# default (fused after 1 cm / 1 degree of motion). The default before that (features first on every frame,
# 8 ORB levels) is an older commit (before d2bed2e): run this script there for it.
FIRST: dict[str, object] = {"track_scale": 1.0, "features": False, "fuse_min_step_m": 0.0, "fuse_min_step_deg": 0.0,
                          "predict_motion": False}
VARIANTS: dict[str, dict[str, object]] = {
    "full size, no features, every frame fused (first)": FIRST,
    "default but every frame fused": {"fuse_min_step_m": 0.0, "fuse_min_step_deg": 0.0},
    "default without the constant-velocity guess (previous default)": {"predict_motion": False},
    "default": {}}


def evaluate(frames: list[SensorFrame], voxel: float, **options) -> dict:
    from clseg_core.sensing.odometry import RgbdOdometry
    odo = RgbdOdometry(voxel_size=voxel, **options)
    gt0 = np.linalg.inv(frames[0].T_map_camera)
    errors, ms = [], []
    for f in frames:
        r = odo.track(f.depth_m(), f.K, f.color)
        errors.append(float(np.linalg.norm(r.T_map_camera[:3, 3] - (gt0 @ f.T_map_camera)[:3, 3])))
        ms.append(r.ms)
    path = sum(float(np.linalg.norm(a.T_map_camera[:3, 3] - b.T_map_camera[:3, 3])) for a, b in zip(frames, frames[1:]))
    return {"errors": errors, "ms": ms[1:], "path": path, "lost": odo.lost, "frames": len(frames),
            "feature_inits": odo.feature_inits, "feature_only": odo.feature_only, "fused": odo.fused,
            "predicted": odo.predicted}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="320x240,640x480")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--voxel", type=float, default=0.02, help="odometry model voxel [m] (pose_intake's default)")
    ap.add_argument("--steps", default="1,3", help="use every k-th frame (k = 3: three times the motion per frame)")
    args = ap.parse_args(argv)
    retain_freed_memory()
    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    seqs = sequences(args.frames)
    print(f"odometry benchmark: frame to model, {args.voxel * 100:.0f} cm model, one core; position error "
          "relative to the first frame (m)")
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        for step in (int(k) for k in args.steps.split(",")):
            for name, frames in seqs.items():
                sub = resized(frames[::step], w, h)
                for variant, options in VARIANTS.items():
                    r = evaluate(sub, args.voxel, **options)
                    e = np.asarray(r["errors"])
                    print(f"  {name} every {step}, {w}x{h}, {variant}: {r['frames']} frames, path {r['path']:.2f} m; "
                          f"error median {np.median(e):.3f} max {e.max():.3f} final {e[-1]:.3f} "
                          f"({e[-1] / max(r['path'], 1e-9):.1%} of the path); {r['lost']} lost; "
                          f"{np.median(r['ms']):.1f} ms/frame median (p95 {np.percentile(r['ms'], 95):.1f}); "
                          f"{np.mean(r['ms']):.1f} mean; feature start {r['feature_inits']}, features alone "
                          f"{r['feature_only']}, predicted {r['predicted']}, fused {r['fused']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
