# One synchronised RGB-D frame with its camera pose and the network's prediction: what the pose
# intake node hands to the mapper, the pseudo-label node and the trainer (`frames`).

std_msgs/Header header               # stamp of the colour image; frame_id = map frame (e.g. "map")

uint64 frame_index                   # running index of the frame in the recording, from 0
uint32 task_id                       # task the frame belongs to (TaskEvent.task_id)
bool is_keyframe                     # passed the keyframe selection (translation/rotation/time)

sensor_msgs/Image color              # rgb8 colour image
sensor_msgs/Image depth              # REP 118 depth registered to color: 32FC1 metres or 16UC1 mm,
                                     # 0 or NaN = invalid; same height/width as color
sensor_msgs/CameraInfo camera_info   # intrinsics of color (and of the registered depth)

geometry_msgs/Pose camera_to_map     # pose of the camera optical frame (z forward, x right,
                                     # y down) in the map frame [m, unit quaternion]
bool pose_estimated                  # true: pose from the RGB-D odometry fallback, not tf / SLAM

ClassProbabilities prediction        # the segmentation network's top-k for this colour image;
                                     # empty (k = 0) if none was available
sensor_msgs/Image ground_truth       # mono8 NYU40 labels when the recording has them, else empty
