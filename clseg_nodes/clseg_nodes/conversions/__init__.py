"""rclpy message <-> ROS-free type conversions, one module per message family: `core` (images, camera
info, stamps, poses, class probabilities), `map` (MapBlockUpdate and RGBDFrame), `foxglove` (the
Foxglove SDK messages of the foxglove_bridge node)."""
