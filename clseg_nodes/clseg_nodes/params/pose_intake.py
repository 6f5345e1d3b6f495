"""Parameters of clseg_nodes/pose_intake."""
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("pose_intake", [
    Param("pose_source", "tf", "Where camera poses come from", read_only=True, choices=("tf", "pose_topic", "odometry"),
          doc="`tf`: `map_frame` → image frame at the image stamp; `pose_topic`: a `geometry_msgs/PoseStamped` "
              "on `pose`; `odometry`: estimated by RGB-D odometry."),
    Param("odometry_fallback", True, "Estimate poses by RGB-D odometry when tf never has a camera pose", read_only=True,
          doc="With `tf`: when tf has no camera pose for a frame and never had one."),
    Param("odometry_voxel_size", 0.02, "Odometry model voxel [m]",
          read_only=True, range=(0.005, 0.2)),
    Param("odometry_depth_max", 4.0, "Odometry max depth [m]", read_only=True,
          range=(0.5, 20.0)),
    Param("odometry_min_fitness", 0.3,
          "Odometry: min share of matched pixels (a frame below is lost)", read_only=True, range=(0.0, 1.0)),
    Param("odometry_track_scale", 0.5,
          "Odometry: image scale of the alignment (1.0, 0.5 or 0.25)", read_only=True, range=(0.25, 1.0),
          doc="The model is ray-cast and the frame aligned at this scale; frames are still fused at full size."),
    Param("odometry_features", True,
          "Odometry: start the alignment from ORB feature motion (large motion)", read_only=True,
          doc="OpenCV ORB, PnP + RANSAC with the previous depth: larger motion between frames, and flat close-ups "
              "where depth alone is degenerate (then the feature motion alone stands when 60+ agree)."),
    Param("odometry_predict_motion", True,
          "Odometry: while the motion is large, start the alignment from the last step repeated", read_only=True,
          doc="A constant-velocity guess, tried before the colour features (which run only when its alignment "
              "fails): 7-Scenes seq-b at 1 cm per frame 20–27 -> 13–14 ms a frame, the same errors (docs/benchmarks.md)."),
    Param("odometry_fuse_min_step", 0.01,
          "Odometry: fuse a frame into the model only after this much camera motion [m] (or 1 degree)",
          read_only=True, range=(0.0, 0.5),
          doc="Every frame is tracked; a frame is fused only when the camera moved this far or turned 1 degree "
              "since the last fused one (fusion is a third of the time per frame). 0 fuses every frame."),
    Param("map_frame", "map", "Fixed frame of the camera poses"),
    Param("camera_frame", "", "Camera frame ('' = colour header frame_id)"),
    Param("sync_tolerance_ms", 20.0, "Max stamp difference of a frame's messages [ms]", range=(0.0, 1000.0)),
    Param("tf_timeout", 1.0, "Seconds (of frame time) a frame waits for its pose", range=(0.0, 60.0)),
    Param("tf_cache_time", 10.0, "Seconds of transforms kept behind the newest one of each tf edge",
          range=(0.1, 3600.0),
          doc="As tf2's Buffer cache_time (also 10 s there): older transforms are dropped, so that a long run "
              "does not grow the buffer (about 25 MB an hour at 30 Hz otherwise). Must exceed tf_timeout: a "
              "frame older than the cache behind the newest transform cannot get its pose."),
    Param("time_jump_tolerance", 0.1, "Seconds stamps may go back before sync, tf and keyframes are reset",
          range=(0.0, 3600.0),
          doc="When the stamps of one stream (or one tf edge) go back by more (a looping bag, a restarted "
              "recording, a clock reset), sync, tf buffer (static transforms kept), keyframes and odometry are "
              "reset with a warning; without it every later frame would be dropped as out of order. "
              "Messages of the old timeline that arrive after the jump (a late prediction or transform) are "
              "dropped and counted, not taken for a second jump."),
    Param("with_prediction", True, "Pair each frame with the network's probabilities", read_only=True),
    Param("with_ground_truth", False, "Attach ground-truth labels", read_only=True),
    Param("with_frame_meta", False, "Task id per frame from frame_meta", read_only=True,
          doc="Each frame's task id from `frame_meta` (clseg recordings) instead of task events; adds "
              "`frame_meta` (`clseg_msgs/FrameMeta`) to the synchronised streams."),
    Param("keyframe_translation", 0.0, "Keyframe: min translation [m]",
          range=(0.0, 100.0), doc="All three keyframe thresholds 0: every frame is a keyframe."),
    Param("keyframe_rotation", 0.0, "Keyframe: min rotation [deg]",
          range=(0.0, 360.0)),
    Param("keyframe_interval", 0.0, "Keyframe: period [s]",
          range=(0.0, 3600.0),
          doc="One keyframe per interval of frame time, on a fixed schedule: a frame up to a quarter "
              "of the interval early counts (0.1 at 30 Hz is every third frame), and a frame the "
              "segmentation node skipped delays one keyframe, not the ones after it. A keyframe by "
              "motion restarts the schedule."),
    Param("keyframes_only", False, "Publish only keyframes"),
    Param("report_period", 10.0, "Seconds between drop reports", range=(0.1, 3600.0)),
])
