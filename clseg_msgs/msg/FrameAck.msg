# Acknowledgement that a node has finished with a frame; the bag player in lockstep mode publishes
# the next frame only when every node it waits for has acknowledged the previous one (`frame_acks`).

std_msgs/Header header     # stamp of the acknowledged frame's colour image

uint64 frame_index         # running index of the acknowledged frame
string node_name           # fully qualified name of the acknowledging node
bool dropped               # true: the node rejected the frame (bad input); it is still done with it
string reason              # why it was dropped, "" otherwise
