# The robot's half of a graph split over two machines (docs/two_hosts.md): everything but the trainer.
# On the robot:        ./clseg launch params/robot_graph.yaml
# On the trainer host: ./clseg launch params/trainer_host_graph.yaml
# Both with the same ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and
# FASTRTPS_DEFAULT_PROFILES_FILE pointing at a filled-in copy of params/fastdds_two_hosts.xml.
# The player stands in for the camera driver (replace it with the driver's launch on a real robot);
# it waits for the trainer on the other machine too (nodes are found across the link).
graph:
  name: robot
  from: replay_graph.yaml   # the same nodes, parameters and remappings
  without: [trainer]        # ... less the trainer, which runs on the trainer host
