"""What one labelled-mesh message costs (the mapper's semantic_map/mesh, the Foxglove bridge's
/semantic_map/mesh), per triangle budget (`mesh_max_triangles`), on a sample-sized map.

The map: the sample target's first room (`target_refurnished` seed 21, 200 frames at 320x240, ground-
truth labels, the mapper's map parameters from its table), integrated here (about 40 s), or loaded
with --map (an .npz from --save-map or ~/save_map). Per budget: SemanticMap.labelled_mesh (marching
cubes + labels + decimation), the Marker (conversions.map.mesh_marker), its serialisation (what
publish does), and on the bridge's side the SceneUpdate made from the deserialised Marker
(conversions.foxglove.map_mesh) and its protobuf encoding; message sizes. Each step repeated
--repeats times, the fastest kept (the machine is shared). Needs the colcon build (./clseg bench).

    ./clseg bench mesh [--budgets 0,50000,20000,10000] [--repeats 3] [--map F.npz] [--save-map F.npz]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Callable

from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header
from visualization_msgs.msg import Marker

from clseg_core.common.allocator import retain_freed_memory
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.sim.synth import generate_scene
from clseg_nodes.conversions.foxglove import map_mesh
from clseg_nodes.conversions.map import mesh_marker
from clseg_nodes.params.mapper import PARAMS
from clseg_nodes.params.semantic_map import map_kwargs


def sample_map(frames: int) -> SemanticMap:
    m = SemanticMap(**map_kwargs(PARAMS.resolve()))
    for f in generate_scene("target_refurnished", 21, frames, 320, 240):
        m.integrate(f, labels=f.labels)
    return m


def fastest(f: Callable[[], Any], repeats: int) -> tuple[Any, float]:
    """(result, fastest wall time in ms) of `repeats` calls."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        best = min(best, (time.perf_counter() - t0) * 1e3)
    return out, best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budgets", default="0,50000,20000,10000", help="mesh_max_triangles values (0 = no limit)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=200, help="frames of the room to integrate (without --map)")
    ap.add_argument("--map", type=Path, help="load this map instead of integrating the room")
    ap.add_argument("--save-map", type=Path, help="save the integrated map here (for --map next time)")
    args = ap.parse_args(argv)
    retain_freed_memory()
    t0 = time.perf_counter()
    m = SemanticMap.load(args.map) if args.map else sample_map(args.frames)
    print(f"map: {m.block_count} blocks, {m.labeled_voxel_count} labelled voxels, version {m.version} "
          f"({'loaded' if args.map else 'integrated'} in {time.perf_counter() - t0:.0f} s)")
    if args.save_map:
        print(f"saved {m.save(args.save_map)}")
    header = Header(frame_id="map")
    print("budget | triangles (vertices) | labelled_mesh ms | Marker ms | serialise ms | Marker MB | "
          "bridge SceneUpdate ms | encode ms | SceneUpdate MB")
    for budget in (int(b) for b in args.budgets.split(",")):
        mesh, t_mesh = fastest(lambda: m.labelled_mesh(budget), args.repeats)
        msg, t_marker = fastest(lambda: mesh_marker(mesh, header), args.repeats)
        data, t_ser = fastest(lambda: serialize_message(msg), args.repeats)
        received = deserialize_message(data, Marker)
        scene, t_scene = fastest(lambda: map_mesh(received), args.repeats)
        encoded, t_enc = fastest(scene.encode, args.repeats)
        print(f"{budget or 'none'} | {len(mesh)} of {mesh.source_triangles} ({len(mesh.vertices)}) | {t_mesh:.0f} | "
              f"{t_marker:.0f} | {t_ser:.0f} | {len(data) / 1e6:.2f} | {t_scene:.0f} | {t_enc:.0f} | "
              f"{len(encoded) / 1e6:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
