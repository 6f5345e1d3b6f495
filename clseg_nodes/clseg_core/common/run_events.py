"""Run events: what a node did that a tool needs to know, as JSON lines in one file.

The evaluation needs facts from the nodes (the player is done, a task's hindsight labels are out,
a task was trained and its checkpoint published, the segmentation node swapped weights in), with
their times. Reading them from log wording broke whenever a log line was reworded; these events
are the interface instead. Every node of a run appends to the same file, named by the environment
variable ``CLSEG_EVENTS`` (unset: no events are written, nodes log as always):

    {"t": 1766.25, "node": "trainer", "event": "task_trained", "task": 1, "images_per_s": 5.9, ...}

``t`` is the wall-clock time (s since the epoch) on the node's host. Each event is one ``write`` of
one line to a file opened with ``O_APPEND``, so lines of different processes never interleave.
Events (and their fields) written today:

    player         progress              percent (of the bag's time span, every 5 %), frames
    player         done                  messages, frames, wall_s, ack_timeouts
    pseudo_labels  hindsight_progress    task, labels (published so far), of (every tenth of them)
    pseudo_labels  hindsight_done        task, labels
    trainer        checkpoint_published  version, task, step, after_last_label_s (null: no label yet)
    trainer        task_trained          task, steps, images, images_per_s, version,
                                         after_last_label_s, after_first_label_s, refused
    segmentation   checkpoint_swapped    version, task
    pose_intake    sync_high_water       messages ({stream: most held at once}), waiting_for_tf
                                         (each time either rises)
    mapper         update_high_water     bytes (of the largest map update so far), blocks, frame_index
                                         (each time it rises)
    any node       memory_trace          rss_mb, traced_mb, peak_mb, growth ([{where, by, mb, diff_mb,
                                         count_diff}]: the allocation sites that grew most since the first
                                         trace), every period where CLSEG_TRACE_MEMORY is set
                                         (clseg_core.common.memory_trace)

No ROS imports.
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

ENV = "CLSEG_EVENTS"


class RunEvents:
    """Appends a node's events to the run's events file (nothing when ``path`` is None)."""

    def __init__(self, node: str, path: str | os.PathLike | None = None) -> None:
        self.node = node
        self.path = None if path is None or path == "" else Path(path)
        self._fd: int | None = None
        self.error: str | None = None        # why events could not be written, once

    @classmethod
    def from_env(cls, node: str) -> "RunEvents":
        return cls(node, os.environ.get(ENV))

    def emit(self, event: str, **fields: Any) -> None:
        if self.path is None:
            return
        record = {"t": round(time.time(), 6), "node": self.node, "event": event,
                  **{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in fields.items()}}
        line = (json.dumps(record) + "\n").encode()
        try:
            if self._fd is None:
                self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            os.write(self._fd, line)
        except OSError as exc:   # a full disk must not stop the node; the reader reports the gap
            self.error = f"could not append to the events file {self.path}: {exc}"

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def read_events(path: str | os.PathLike, event: str | None = None) -> list[dict]:
    """The events of a run in file order (only ``event`` ones if given). A missing file is no
    events; a last line cut off by a crash is skipped."""
    p = Path(path)
    if not p.is_file():
        return []
    out = []
    for line in p.read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and (event is None or rec.get("event") == event):
            out.append(rec)
    return out
