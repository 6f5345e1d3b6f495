# Parameters of the mapper and of the pseudo-label node's map replica (they must agree);
# see docs/nodes/mapper.md and docs/nodes/pseudo_labels.md.
/**:
  ros__parameters:
    voxel_size: 0.05
    block_resolution: 8     # 16 x 5 cm blocks make Open3D's ray cast skip thin surfaces
    block_count: 4000
    truncation: 4.0
    depth_min: 0.1
    depth_max: 5.0
    r_sub: 0              # 0 = eq. 4.4 (5 at 5 cm with the Kinect focal length)
    th_net: 0.0
    measurement_model: kimera
    p_meas: 0.8
    confidence_weight: 1.0
    label_band: 1
    max_translation: 0.5
    max_rotation: 30.0
    relocalise_after: 5
