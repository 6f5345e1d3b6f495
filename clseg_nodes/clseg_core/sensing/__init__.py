"""From sensor streams to frames: approximate time sync, the tf buffer, keyframe selection, RGB-D
odometry for recordings without poses."""
