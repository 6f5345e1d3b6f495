"""ROS-free core of clseg: algorithms and data handling, importable and testable without rclpy.

Subpackages, lowest first (a package imports only from those above it, `io` also from `sensing.tf_buffer`):

* `common`: what every layer shares: repository paths, the NYU40 label set, rigid transforms, image
  decoding, the `SensorFrame` type, metrics, run events, the allocator and torch-device settings;
* `io`: recordings: the standard bag layout, reading any rosbag2, bag tools, dataset converters,
  DDS message-loss counting;
* `sensing`: what turns sensor streams into frames: time sync, the tf buffer, keyframes, RGB-D odometry;
* `mapping`: the voxel semantic map and the pseudo labels made from it (ray cast, hindsight
  refinement, 2D refinements, label-free quality);
* `learning`: Fast-SCNN, inference, supervised and continual training, the replay buffer,
  augmentations, checkpoints;
* `sim`: synthetic rooms with exact labels, the bundled sample, the pre-training bank.
"""
