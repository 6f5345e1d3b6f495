# Intel RealSense ROS 2 driver (realsense2_camera 4.x, `align_depth.enable: true`), poses from a
# SLAM's tf (map -> ... -> camera_color_optical_frame). Used by `./clseg convert driver`.
color_topic: /camera/camera/color/image_raw                     # rgb8 (bgr8 also accepted)
depth_topic: /camera/camera/aligned_depth_to_color/image_raw    # 16UC1 mm, registered to color
camera_info_topic: /camera/camera/color/camera_info
map_frame: map
camera_frame: ""           # "" = the color image's header.frame_id (camera_color_optical_frame)
labels_topic: ""           # a mono8 NYU40 ground-truth topic, if the bag has one
sync_tolerance_ms: 20      # color and depth stamps further apart are not paired
tf_tolerance_ms: 50        # how far a pose may be extrapolated beyond the last tf
