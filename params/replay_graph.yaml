# The whole graph on a recording, in real time: ./clseg launch params/replay_graph.yaml
# (run ./clseg synth --sample first, or point the player's bag at your own standard-layout bag).
# Subscribe to /pseudo_labels, /segmentation/overlay or /semantic_map/cloud to watch it; for a
# deterministic run that drops nothing use ./clseg eval instead (lockstep). The trainer retrains the
# network on each task's hindsight pseudo labels after the task (checkpoints in runs/trainer, also
# published on /checkpoints and swapped into the segmentation node); /trainer/status shows progress.
graph:
  name: replay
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
    - name: trainer
      executable: trainer
      params: [trainer.yaml]
      parameters: {output_dir: runs/trainer, pretrain_bag: bags/sample/source}
    - name: player
      executable: player
      params: [player.yaml]
      # real time; task_gate_topic: after each task, wait until the trainer has trained it
      parameters: {bag: bags/sample/target, rate: 1.0, task_gate_topic: /trainer/status,
                   wait_for_nodes: [segmentation, pose_intake, mapper, pseudo_labels, trainer]}
