# The robot's half of a graph split over two machines (docs/two_hosts.md): everything but the trainer.
# On the robot:        ./clseg launch params/robot_graph.yaml
# On the trainer host: ./clseg launch params/trainer_host_graph.yaml
# Both with the same ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and
# FASTRTPS_DEFAULT_PROFILES_FILE pointing at a filled-in copy of params/fastdds_two_hosts.xml.
# The player stands in for the camera driver (replace it with the driver's launch on a real robot).
graph:
  name: robot
  use_sim_time: true
  nodes:
    - name: segmentation
      executable: segmentation
      params: [segmentation.yaml]
      remappings: {color/image_raw: /camera/color/image_raw}
    - name: pose_intake
      executable: pose_intake
      params: [pose_intake.yaml]
      # Keyframes at 10 Hz (every third frame of a 30 Hz camera, on a schedule that a frame the
      # segmentation node skipped does not shift); all frames are segmented. The map and the online
      # pseudo labels keep up with that on 2 cores beside segmentation at 30 Hz and training
      # (./clseg bench live, docs/benchmarks.md "Live").
      parameters: {with_frame_meta: true, keyframe_interval: 0.1, keyframes_only: true}
      remappings: {color/image_raw: /camera/color/image_raw, depth/image_raw: /camera/depth/image_raw,
                   color/camera_info: /camera/color/camera_info, frame_meta: /frame_meta}
    - name: mapper
      executable: mapper
      params: [mapper.yaml]
    - name: pseudo_labels
      executable: pseudo_labels
      params: [mapper.yaml]
      # Online labels read at the frame's measured points, without a ray cast (3-4 ms instead of
      # 21-30 a label; 98.3 % of the pixels the same; no depth check): with the cast the node labels
      # about half the keyframes live. Hindsight labels always cast.
      parameters: {mode: both, online_raycast: false}
    - name: player
      executable: player
      params: [player.yaml]
      # waits for the trainer on the other machine too (nodes are found across the link)
      parameters: {bag: bags/sample/target, rate: 1.0, task_gate_topic: /trainer/status,
                   wait_for_nodes: [segmentation, pose_intake, mapper, pseudo_labels, trainer]}
