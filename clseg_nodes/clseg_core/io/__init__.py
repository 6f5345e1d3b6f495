"""Recordings: the standard clseg bag layout (bag_io), reading any rosbag2 (bag_source), bag tools,
dataset converters, and DDS message-loss counting (sequence_loss)."""
