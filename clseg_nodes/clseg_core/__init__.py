"""ROS-free core of clseg: algorithms and data handling, importable and testable without rclpy."""
