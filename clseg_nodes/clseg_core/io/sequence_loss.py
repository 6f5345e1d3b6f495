"""Messages lost between a publisher and a subscriber, from gaps in DDS publication sequence numbers
(rclpy hands them to a subscription callback that takes the message info)."""
from __future__ import annotations

import time


class LossCounter:
    """Messages a topic's publisher sent that never arrived, from gaps in its sequence numbers.

    Sequence numbers are per publisher and the message info does not say which publisher sent a
    message, so gaps are counted only while the topic has one publisher; messages received while it
    has several are counted as `untracked`. A sequence number that goes back is a new publisher
    (a restarted node, a looping player): counting starts again from it.
    """

    def __init__(self) -> None:
        self.last: int | None = None
        self.first: int | None = None  # the first sequence number seen: what came before was never counted
        self.lost = 0
        self.untracked = 0
        self.publishers = 1
        self.warned_at = -1e9
        self._checked_at = -1e9

    def needs_publisher_count(self) -> bool:
        now = time.monotonic()
        if now - self._checked_at >= 1.0:  # the graph query is not free: once a second
            self._checked_at = now
            return True
        return False

    def add(self, seq: int | None, publishers: int) -> bool:
        """Count one received message; True when it revealed new loss."""
        self.publishers = publishers
        if seq is None or publishers != 1:
            self.untracked += 1
            self.last = None
            return False
        if self.first is None:
            self.first = seq
        gap = 0 if self.last is None or seq <= self.last else seq - self.last - 1
        self.last = seq
        self.lost += gap
        return gap > 0
