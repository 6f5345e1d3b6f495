"""Approximate time synchronisation of several message streams without ROS (message_filters is
not on PyPI). One stream is the reference (the colour image); each reference message is matched
with the nearest-stamped message of every other stream within a tolerance, as soon as no closer
message can still arrive (streams arrive in stamp order)."""
from __future__ import annotations

from collections import Counter, deque
from typing import Any, Callable


class FrameSync:
    """Matches messages of `streams` to messages of `reference` by stamp.

    `add()` returns the sets completed by the new message: (stamp_ns, {stream: item}) with the
    reference's stamp. A reference message that cannot be matched is dropped and counted in
    `dropped` with the reason ("no depth within 20.0 ms", "camera_info missing"...).
    """

    def __init__(self, reference: str, others: list[str], tolerance_ns: int, max_pending: int = 30,
                 on_drop: Callable[[int, Any, str], None] | None = None) -> None:
        self.reference = reference
        self.others = list(others)
        self.tolerance_ns = tolerance_ns
        self.max_pending = max_pending
        self.buffers: dict[str, deque[tuple[int, Any]]] = {s: deque(maxlen=max_pending) for s in [reference, *others]}
        self.dropped: Counter[str] = Counter()
        # the most messages each stream has held at once: what the buffers cost at their worst (a
        # process's resident memory stays at such a peak, see clseg_core/common/allocator.py)
        self.high_water: Counter[str] = Counter()
        self.on_drop = on_drop  # called with (stamp, reference item, reason) for each dropped frame

    def add(self, stream: str, stamp_ns: int, item: Any) -> list[tuple[int, dict[str, Any]]]:
        if stream not in self.buffers:
            raise KeyError(f"unknown stream '{stream}'; streams: {sorted(self.buffers)}")
        buf = self.buffers[stream]
        if buf and stamp_ns < buf[-1][0]:
            self.dropped[f"{stream} out of order"] += 1
            return []
        if stream == self.reference and len(buf) == buf.maxlen:
            self._drop_oldest_reference()
        buf.append((stamp_ns, item))
        if len(buf) > self.high_water[stream]:
            self.high_water[stream] = len(buf)
        return self._match()

    def reset(self) -> None:
        """Forget every waiting message (a bag loop or a clock jump: old stamps would never match)."""
        for buf in self.buffers.values():
            buf.clear()

    def _drop_oldest_reference(self) -> None:
        stamp, item = self.buffers[self.reference].popleft()
        late = [s for s in self.others if not self.buffers[s] or self.buffers[s][-1][0] < stamp]
        self._dropped(stamp, item, f"{', '.join(late) or 'partner'} missing or late")

    def _dropped(self, stamp: int, item: Any, reason: str) -> None:
        self.dropped[reason] += 1
        if self.on_drop is not None:
            self.on_drop(stamp, item, reason)

    def _match(self) -> list[tuple[int, dict[str, Any]]]:
        out: list[tuple[int, dict[str, Any]]] = []
        refs = self.buffers[self.reference]
        while refs:
            t, ref_item = refs[0]
            matched = {self.reference: ref_item}
            for s in self.others:
                buf = self.buffers[s]
                if not buf or buf[-1][0] < t:
                    return out  # a closer message may still come: wait (bounded by max_pending)
                best = min(buf, key=lambda e: abs(e[0] - t))
                if abs(best[0] - t) > self.tolerance_ns:
                    refs.popleft()
                    self._dropped(t, ref_item, f"no {s} within {self.tolerance_ns / 1e6:.1f} ms")
                    break
                matched[s] = best[1]
            else:
                refs.popleft()
                for s in self.others:  # older partners can no longer match a later reference
                    buf = self.buffers[s]
                    while len(buf) > 1 and buf[0][0] < t - self.tolerance_ns:
                        buf.popleft()
                out.append((t, matched))
        return out


class TimeJumpDetector:
    """Sees stamps go back: per key (a stream, a tf edge), the newest stamp so far; a stamp more than
    `tolerance_ns` older than it is a jump (a looping bag, a restarted recording, a clock reset).
    Messages of one stream from one publisher arrive in order, so anything beyond a small
    tolerance is not reordering.

    Across streams there is no order: when one stream has jumped, another may still deliver a few
    messages of the old timeline (the segmentation node's last predictions, a tf message in flight).
    :meth:`stale` tells those apart, so that they are dropped instead of being taken for a second
    jump, which would reset everything the new timeline has gathered so far."""

    def __init__(self, tolerance_ns: int) -> None:
        self.tolerance_ns = tolerance_ns
        self.newest: dict[str, int] = {}
        self._old_newest: int | None = None   # newest stamp of the timeline before the last jump
        self._jumped_to = 0                   # the stamp that jumped

    def check(self, key: str, stamp_ns: int) -> int:
        """How far back `stamp_ns` jumped (ns; 0 = no jump). After a jump every key starts afresh."""
        newest = self.newest.get(key, 0)
        if newest - stamp_ns > self.tolerance_ns:
            self._old_newest = max(self.newest.values())
            self._jumped_to = stamp_ns
            self.newest = {key: stamp_ns}
            return newest - stamp_ns
        self.newest[key] = max(newest, stamp_ns)
        return 0

    def stale(self, key: str, stamp_ns: int) -> bool:
        """True for a message of the timeline before the last jump: its key has not been seen since
        the jump, its stamp is ahead of the new timeline by more than the tolerance and nearer the old
        timeline's newest stamp than the stamp that jumped. (Once the new timeline has got that far,
        nothing is stale, so a stream that was silent for a while is never shut out.)"""
        if self._old_newest is None or key in self.newest:
            return False
        return (stamp_ns > max(self.newest.values()) + self.tolerance_ns
                and stamp_ns - self._jumped_to > self._old_newest - stamp_ns)
