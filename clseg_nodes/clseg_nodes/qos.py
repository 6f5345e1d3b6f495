"""QoS profiles shared by the nodes (one definition each)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# The last message stays with the publisher and reaches every late subscriber (ROS 1's "latched"):
# checkpoints, trainer status, task events.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /tf_static as tf2 publishes it (transient local, a deep history of static transforms).
TF_STATIC = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
