"""QoS profiles shared by the nodes (one definition each)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# The last message stays with the publisher and reaches every late subscriber (ROS 1's "latched"):
# checkpoints, trainer status, task events.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /tf_static as tf2 publishes it (transient local, a deep history of static transforms).
TF_STATIC = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def pipeline(depth: int) -> QoSProfile:
    """Frames, probabilities, map updates, pseudo labels and acks between clseg's own nodes.

    Reliable and transient local, at both ends: with volatile durability a reader drops what a writer
    sent before the *reader* had matched it, even when the writer had already matched the reader
    (Fast DDS issue #2641) — the lost first frame of a run. A transient-local reader gets the writer's
    last `depth` messages once it matches. The writer keeps that history anyway (reliable, keep last).
    Publishers to these topics must be transient local too: a transient-local reader does not match a
    volatile writer (a volatile reader, e.g. a viewer, matches ours)."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


# map_updates. The writer's history: transient local keeps all of it for late joiners, where volatile frees
# what every reader acknowledged (measured, a 4-minute soak: depth 200 held 1.1 GB more in the mapper), so
# the last 20 (a few MB each): enough for a replica whose DDS match completes after the first updates.
# The reader's queue is deep (200) for a replica busy ray casting; a replica that joins late gets a snapshot.
UPDATES_QOS = pipeline(20)
UPDATES_READER_QOS = pipeline(200)
