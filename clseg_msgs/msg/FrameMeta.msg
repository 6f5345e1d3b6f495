# Per-frame bookkeeping written by the converters (`frame_meta`): which task a frame belongs to and
# whether it is a training or a test frame (per scene the first 80 % train, the last 20 % test).

std_msgs/Header header     # same stamp as the frame's colour image

uint64 frame_index         # running index of the frame in the recording, from 0
uint32 task_id             # TaskEvent.task_id of the frame's task

uint8 split                # one of:
uint8 SPLIT_TRAIN = 0
uint8 SPLIT_TEST = 1
