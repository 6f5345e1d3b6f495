# Parameters of the segmentation node (clseg_nodes/segmentation); see docs/nodes/segmentation.md.
/**:
  ros__parameters:
    input_height: 240
    input_width: 320
    device: cpu
    threads: 1
    k: 3
    output_scale: 0.25
    backend: auto              # onnxruntime on the CPU (same labels as torch, ~2x the frames/s), else torch
    ack_frames: false
    report_period: 10.0
