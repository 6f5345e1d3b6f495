"""What the mapper's map_updates cost on a link, per compression (mapper `update_compression`).

The sample target's first room (`bags/sample/target`, task 1: 200 frames of 320x240 at 30 Hz), every
--every-th frame a keyframe (3: 10 keyframes/s), the shipped network's predictions fused with the
mapper's map parameters (its table), each keyframe's update made as the mapper makes it
(conversions.map.update_msg on the blocks the frame touched) and serialised (what publish does); on
the replica's side deserialised and decoded (export_from_msg). Per compression: serialised bytes per
update, MB/s at the keyframe rate, encode and decode ms (median over the updates after the first
--skip, the fastest of --repeats passes: the machine is shared). Before the table, what every
compression shares: the mapper's export of the touched blocks (SemanticMap.export_blocks, timed as the
frames are fused) and the replica's apply_blocks of each update (fastest of --repeats replicas).
Needs the colcon build (./clseg bench).

    ./clseg bench map_updates [--every 3] [--repeats 3] [--bag bags/sample/target]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from statistics import median

from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.io.bag_io import read_frames
from clseg_core.learning.checkpoint import SHIPPED_CHECKPOINT
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_msgs.msg import MapBlockUpdate
from clseg_nodes.conversions.map import CODECS, export_from_msg, update_msg
from clseg_nodes.params.mapper import PARAMS
from clseg_nodes.params.semantic_map import map_kwargs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", type=Path, default=Path("bags/sample/target"))
    ap.add_argument("--every", type=int, default=3, help="every k-th frame is a keyframe (3: 10/s at 30 Hz)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip", type=int, default=5, help="updates left out of the medians (the map's first frames)")
    args = ap.parse_args(argv)
    retain_freed_memory()
    import torch
    torch.set_num_threads(1)
    from clseg_core.learning.segmenter import Segmenter
    from clseg_tools.eval.continual import load_model
    seg = Segmenter(load_model(SHIPPED_CHECKPOINT), (240, 320), threads=1)
    frames = [bf.frame for bf in read_frames(args.bag) if bf.task_id == 1][::args.every]
    smap = SemanticMap(**map_kwargs(PARAMS.resolve()))
    exports, export_ms = [], []
    for f in frames:
        version = smap.version
        labels, ids, probs = seg.predict(f.color)
        smap.integrate(f, labels=labels, top_k_ids=ids, top_k_probs=probs)
        t0 = time.perf_counter()
        exports.append(smap.export_blocks(smap.blocks_touched_since(version)))
        export_ms.append((time.perf_counter() - t0) * 1e3)
    apply_ms = [float("inf")] * len(exports)
    for _ in range(args.repeats):   # the replica's side: every update applied in order to a fresh map
        replica = SemanticMap(**map_kwargs(PARAMS.resolve()))
        for i, e in enumerate(exports):
            t0 = time.perf_counter()
            replica.apply_blocks(e)
            apply_ms[i] = min(apply_ms[i], (time.perf_counter() - t0) * 1e3)
    exports, export_ms, apply_ms = exports[args.skip:], export_ms[args.skip:], apply_ms[args.skip:]
    rate = 30.0 / args.every
    print(f"{args.bag} task 1: {len(frames)} keyframes (every {args.every}: {rate:.0f}/s at 30 Hz), "
          f"{len(exports)} updates measured; median blocks per update "
          f"{median(len(e['block_keys']) for e in exports):.0f}, labelled voxels {median(len(e['label_voxels']) for e in exports):.0f}")
    print(f"mapper's export of the touched blocks: {median(export_ms):.1f} ms median; replica's apply_blocks: "
          f"{median(apply_ms):.1f} ms median")
    print("| compression | kB per update (median) | MB/s at the keyframe rate | encode ms | decode ms |")
    print("|---|---:|---:|---:|---:|")
    header = Header(frame_id="map")
    for compression in ["", *CODECS]:
        sizes: list[int] = []
        enc, dec = [float("inf")] * len(exports), [float("inf")] * len(exports)
        for _ in range(args.repeats):
            sizes = []
            for i, e in enumerate(exports):
                t0 = time.perf_counter()
                wire = serialize_message(update_msg(e, header, 1, False, compression=compression))
                t1 = time.perf_counter()
                export_from_msg(deserialize_message(wire, MapBlockUpdate))
                t2 = time.perf_counter()
                enc[i], dec[i] = min(enc[i], (t1 - t0) * 1e3), min(dec[i], (t2 - t1) * 1e3)
                sizes.append(len(wire))
        mean = sum(sizes) / len(sizes)
        print(f"| {compression or 'none'} | {median(sizes) / 1e3:.0f} | {mean * rate / 1e6:.1f} | "
              f"{median(enc):.1f} | {median(dec):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
