# Azure Kinect ROS 2 driver (azure_kinect_ros_driver, `depth_registration`), poses from a SLAM's
# tf (map -> ... -> rgb_camera_link). Used by `./clseg convert driver`.
color_topic: /rgb/image_raw                 # bgra8
depth_topic: /depth_to_rgb/image_raw        # 16UC1 mm, registered to color
camera_info_topic: /rgb/camera_info
map_frame: map
camera_frame: ""           # "" = the color image's header.frame_id (rgb_camera_link)
labels_topic: ""
sync_tolerance_ms: 20
tf_tolerance_ms: 50
