"""Parameters of clseg_nodes/pseudo_labels: its own, then the map's (the same as the mapper's)."""
from clseg_nodes.params import Param, ParamTable
from clseg_nodes.params.semantic_map import MAP

PARAMS = ParamTable("pseudo_labels", [
    Param("mode", "online", "When labels are made", read_only=True, choices=("online", "hindsight", "both"),
          doc="`online`: each frame against the map right after it was integrated; `hindsight`: at the end of a "
              "task every keyframe against the final map, as the thesis does; `both`."),
    Param("th_repro", 0.0, "Minimum re-projected confidence (below: unlabeled)", range=(0.0, 1.0)),
    Param("refine", True, "Hindsight refinement: geometric segments + gravity prior", read_only=True),
    Param("segment_weight", 0.3, "Weight of the segment's vote shares",
          read_only=True, range=(0.0, 1.0)),
    Param("prior_strength", 6.0, "Gravity prior [nats] (0 = off)",
          read_only=True, range=(0.0, 20.0),
          doc="Floor-level upward surfaces support `floor`, ceiling-level downward ones `ceiling`, large vertical "
              "planes `wall` (`clseg_core/mapping/priors.py` says exactly what it assumes), each with its share "
              "below; added to the segment's evidence where the views disagree, never a hard overwrite."),
    Param("prior_floor", 1.0, "Share of prior_strength for floor surfaces", read_only=True, range=(0.0, 1.0)),
    Param("prior_ceiling", 1.0, "Share of prior_strength for ceiling surfaces", read_only=True, range=(0.0, 1.0)),
    Param("prior_wall", 0.0, "Share of prior_strength for wall planes", read_only=True, range=(0.0, 1.0),
          doc="Off by default: on the tune rooms it cost 1.2-2.4 points (windows, doors and pictures coplanar "
              "with a wall were pulled to `wall`); it helps networks that miss walls."),
    Param("up_axis", [0.0, 0.0, 1.0], "Up direction of the map frame",
          read_only=True, doc="REP 103: `map` z up."),
    Param("refine_2d", "crf", "2D refinement of each hindsight label with the colour image ('' = none)",
          read_only=True,
          choices=("", "slic", "flow", "crf", "slic+crf"),   # "" + refine_2d.CHOICES
          doc="`clseg_core/mapping/refine_2d.py`, thesis ch. 4: `slic` soft vote per superpixel, `flow` two-view fusion "
              "with the previous label by DIS optical flow, `crf` dense CRF (pydensecrf2); measured in "
              "[pseudo_labels.md](../pseudo_labels.md#2d-refinements). `a+b` applies `a`, then `b` to its result. `crf` by "
              "default: the best on the tune rooms (+1.6 points over the map's labels; `slic+crf` ties it at 30 % more "
              "cost), about 0.4 s a label on one core. The CRF picks the classes; their confidence stays the map's "
              "evidence for them (the CRF's own marginals are near 1 everywhere)."),
    Param("label_at_measured_depth", True, "Read each pixel's label at its measured depth point", read_only=True,
          doc="Where the frame's own depth has a labelled voxel, the label is read there instead of at the ray "
              "cast's hit: the TSDF surface rounds corners and thin parts off and spreads by up to half a voxel at "
              "occluding edges (`clseg_core/mapping/raycast.py`; tune rooms +0.4 points with the CRF). The ray cast "
              "stays where the depth is invalid. For hindsight labels the node keeps each keyframe's depth until "
              "then, in millimetres (2 bytes a pixel: 154 kB a 320x240 keyframe)."),
    Param("online_raycast", True, "Ray-cast the map for online labels", read_only=True,
          doc="`false`: an online label is read at the frame's measured points only, without Open3D's ray cast "
              "(2.8 against 17.7 ms a 320x240 label at 5 cm; the same label at 98.3 % of the pixels, none where the "
              "depth is invalid), and carries no depth check (`depth_error_median` NaN). For live graphs on small "
              "computers; hindsight labels are always ray-cast. Needs `label_at_measured_depth`."),
    Param("hindsight_worker", True, "Run the hindsight pass in a worker process", read_only=True,
          doc="A task's hindsight labels are made in a second process at lower CPU priority (`hindsight_nice`) from a copy "
              "of the final map, and published here one by one as they come: the dense CRF holds Python's lock "
              "for 0.4-1 s a label, so in the node's own thread it stopped the online labels for the whole pass "
              "(`clseg_core/mapping/hindsight.py`). The same labels either way; `false` makes them in the node's "
              "thread (no second process: 0.6 GB resident less when idle, 0.34 GB of it its own; up to 1.1 GB during a pass)."),
    Param("hindsight_nice", 10, "CPU niceness of the hindsight worker", read_only=True, range=(0, 19),
          doc="Higher: the worker yields more to the nodes that must keep up with the camera, and the task's "
              "hindsight labels (and so its training) come later on a busy computer; 0: it competes as an "
              "equal."),
    Param("refine_2d_online", False, "Also 2D-refine the online labels", read_only=True,
          doc="By default only the hindsight labels (the trainer's) are refined: the methods cost 0.2-0.4 s a "
              "frame on one core, far more than the keyframe rate leaves for an online label."),
] + MAP, summary="The map parameters below are the mapper's (the same `params/mapper.yaml`).")
