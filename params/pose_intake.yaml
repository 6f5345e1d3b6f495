# Parameters of pose_intake (clseg_nodes/pose_intake); see docs/nodes/pose_intake.md.
/**:
  ros__parameters:
    pose_source: tf
    map_frame: map
    camera_frame: ""
    sync_tolerance_ms: 20.0
    tf_timeout: 1.0
    with_prediction: true
    with_ground_truth: false
    with_frame_meta: false
    keyframe_translation: 0.0
    keyframe_rotation: 0.0
    keyframe_interval: 0.0
    keyframes_only: false
    report_period: 10.0
