# Start or end of a task (a scene / environment the robot adapts to). Published on `task_events`
# (reliable, transient-local) by the bag player, by the StartTask service or by a user.

std_msgs/Header header     # stamp of the event

uint32 task_id             # 0 = the pre-training task, then 1, 2, ... in the order they occur
string task_name           # human-readable name, e.g. "scene0000_00" or "synth_style_b"

uint8 event                # one of:
uint8 EVENT_START = 0
uint8 EVENT_END = 1
