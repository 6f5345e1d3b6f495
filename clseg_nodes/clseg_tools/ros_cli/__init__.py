"""ros2cli's `topic`, `node`, `param` and `service` verbs over rclpy (ros2cli is not on PyPI):
`./clseg topic echo /pseudo_labels`, `./clseg param set /mapper viz_period 0.5`, ... (docs/ros_cli.md).

One module per command (topic.py, node.py, param.py, service.py), each with `main(argv)`; session.py
holds the command-line node and discovery, convert.py the message <-> YAML conversions."""
