"""rclpy nodes of clseg. Each module holds one node class and a `main()`; they only translate
messages and parameters and call into `clseg_core`, which holds the algorithms."""
