"""Parameters of clseg_nodes/mapper: the map's own (`MAP`, shared with the pseudo-label node's replica), then the node's."""
from clseg_nodes.params import Param, ParamTable
from clseg_nodes.params.semantic_map import MAP

PARAMS = ParamTable("mapper", MAP + [
    Param("use_ground_truth", False, "Fuse ground-truth labels instead of the prediction (the pipeline check)",
          read_only=True),
    Param("autosave_period", 0.0, "Seconds between autosaves (0 = off)", read_only=True, range=(0.0, 86400.0),
          doc="Every period when the map changed, and at each task's end, the map goes to "
              "`save_dir/autosave.npz` + `autosave.json` (task, version), written to a temporary file and renamed, "
              "so a crash mid-write leaves the previous copy whole."),
    Param("resume", False, "Load save_dir/autosave.npz at start", read_only=True,
          doc="And go on with it: what a respawned mapper needs."),
    Param("save_dir", "maps", "Default directory of ~/save_map"),
    Param("viz_period", 2.0, "Seconds between point clouds", range=(0.1, 3600.0)),
    Param("mesh_period", 5.0, "Seconds between labelled meshes on semantic_map/mesh (0 = off)", read_only=True,
          range=(0.0, 3600.0),
          doc="Sent only while someone subscribes, built in a timer (not per frame) and only when the map "
              "changed since the last one (else the last one is sent again). On the sample target's first room "
              "(63 300 triangles before decimation) one mesh of 18 500 triangles cost about 0.5 s of the mapper's "
              "thread on a loaded 2-core machine: 0.19 s labelled_mesh, 0.05 s the Marker, 0.23 s serialising it "
              "(`./clseg bench mesh`)."),
    Param("mesh_max_triangles", 20000, "Most triangles in one mesh message (0 = no limit)", read_only=True,
          range=(0, 10**7),
          doc="A larger surface is decimated by vertex clustering (labels carried over by majority). A Marker "
              "takes 120 bytes per triangle (three points and three colours): 20 000 triangles are 2.4 MB."),
    Param("report_period", 10.0, "Seconds between reports", range=(0.1, 3600.0)),
    Param("update_compression", "none", "Lossless compression of map_updates", choices=("none", "zstd", "lz4"),
          read_only=True,
          doc="For a map replica on another machine: at 10 keyframes/s of 320x240 at 5 cm (the sample's first "
              "target room) the updates are 52 MB/s uncompressed, 4.9 MB/s with zstd, 7.1 with lz4; zstd costs "
              "the mapper up to 18 ms a keyframe and the replica 8 on a loaded 2-core machine, lz4 9 and 3 "
              "(`./clseg bench map_updates`). On one host leave it off: shared memory carries the raw update."),
], summary="`params/mapper.yaml` sets them for every graph; the map parameters (from `voxel_size` to "
           "`relocalise_after`) are the pseudo-label node's too.")
