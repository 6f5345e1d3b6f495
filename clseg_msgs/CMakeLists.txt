cmake_minimum_required(VERSION 3.16)
project(clseg_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ClassProbabilities.msg"
  "msg/PseudoLabel.msg"
  "msg/RGBDFrame.msg"
  "msg/Checkpoint.msg"
  "msg/TaskEvent.msg"
  "msg/FrameMeta.msg"
  "msg/FrameAck.msg"
  "msg/MapBlockUpdate.msg"
  "msg/TrainerStatus.msg"
  "srv/StartTask.srv"
  "srv/SaveMap.srv"
  "srv/LoadMap.srv"
  "srv/ResetMap.srv"
  "srv/SaveCheckpoint.srv"
  DEPENDENCIES builtin_interfaces std_msgs sensor_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
