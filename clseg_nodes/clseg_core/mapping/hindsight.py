"""The hindsight pass: every keyframe of a task labelled against the task's final map (geometric
segments + gravity prior, then the 2D refinement), in the caller's thread or in a worker process.

Why a process: the dense CRF takes 0.4-1 s a 320x240 label and holds Python's GIL while it runs
(pydensecrf's inference does not release it), so in the pseudo-label node's thread, or in any thread of
its process, a task's hundred keyframes stopped the online labels for a minute or more (`bench live`:
0.2 online labels/s with the CRF, 8.2 without). The job carries a copy of the final map
(`SemanticMap.export_blocks`, the map's own parameters) and the keyframes; a `HindsightPass` rebuilds
the map from it and labels them one by one. Both ways run a HindsightPass on such a copy, so they
give the same labels.
No ROS imports.
"""
from __future__ import annotations

import gc
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from clseg_core.common.allocator import release_freed_memory
from clseg_core.mapping.export import BlockExport
from clseg_core.mapping.segments import RefineConfig, refine
from clseg_core.mapping.semantic_map import SemanticMap
from clseg_core.mapping.view_label import view_label


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """A keyframe's depth (metres, 0 = none) as kept until its hindsight label: uint16 millimetres, 2
    bytes a pixel (exact for 16UC1 input, 32FC1 rounded to 1 mm)."""
    return np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16)


def depth_from_mm(depth_mm: np.ndarray | None) -> np.ndarray | None:
    """depth_to_mm's result back in metres (float32); None stays None."""
    return None if depth_mm is None else depth_mm.astype(np.float32) / 1000.0


@dataclass
class HindsightView:
    """One keyframe to label: intrinsics, camera-to-map pose, size, and what the lookups need."""

    K: np.ndarray
    T: np.ndarray
    width: int
    height: int
    depth_mm: np.ndarray | None = None   # depth_to_mm's uint16 mm (0 = none), for label_at_measured_depth
    color: np.ndarray | None = None      # H x W x 3 uint8, for a 2D refinement


@dataclass
class HindsightJob:
    """A task's hindsight pass: the final map (a copy) and its keyframes, in their order."""

    task_id: int
    map_params: dict[str, Any]
    export: BlockExport
    views: list[HindsightView]
    refine: bool = True
    refine_config: RefineConfig = field(default_factory=RefineConfig)
    refine_2d_spec: str = ""

    @classmethod
    def of(cls, task_id: int, smap: SemanticMap, views: list[HindsightView], **options: Any) -> "HindsightJob":
        """The job for `smap` as it is now (its blocks are copied: the map may change or reset after)."""
        return cls(task_id, dict(smap.params), smap.export_blocks(as_stored=True), views, **options)


@dataclass
class HindsightLabel:
    """One keyframe's label: top-k ids (k x H x W uint8) and probabilities (float32), the segment
    confidence of each pixel's label (H x W float32; None without the segment refinement), and the
    ray cast + lookup time."""

    ids: np.ndarray
    probs: np.ndarray
    segment_conf: np.ndarray | None
    raycast_ms: float
    seconds: float = 0.0   # the whole label: lookups and 2D refinement


class HindsightPass:
    """A task's pass: the map rebuilt from the job's copy and refined once; then `label` each view,
    in keyframe order (the flow refinement pairs each with the one before)."""

    def __init__(self, job: HindsightJob) -> None:
        t0 = time.perf_counter()
        self.task_id = job.task_id
        self.map = SemanticMap(**job.map_params)
        self.map.apply_blocks(job.export)
        self.refined = refine(self.map, job.refine_config) if job.refine else None
        self.refine_2d_spec = job.refine_2d_spec
        self.memory: dict = {}   # refine_2d's memory of the previous keyframe (flow's partner)
        self.setup_seconds = time.perf_counter() - t0

    @property
    def detail(self) -> str:
        """What the refinement found and cost, for the node's log line."""
        r = self.refined
        return "" if r is None else (
            f"refined: {r.segments} segments over {r.points} surface points, structural prior on "
            + ", ".join(f"{n} {k}" for k, n in r.structural.items()) + f" segments, {r.ms:.0f} ms")

    def label(self, v: HindsightView) -> HindsightLabel:
        t0 = time.perf_counter()
        res, ids, probs = view_label(self.map, v.K, v.T, v.width, v.height,
                                     table=None if self.refined is None else self.refined.table, color=v.color,
                                     refine_2d_spec=self.refine_2d_spec, memory=self.memory,
                                     depth=depth_from_mm(v.depth_mm))
        seg_conf = None if self.refined is None else self.refined.segment_conf[res.columns].astype(np.float32)
        return HindsightLabel(ids, probs, seg_conf, float(res.raycast_ms + res.lookup_ms),
                              time.perf_counter() - t0)


# The worker process's state: the pass of the task it is labelling (one worker, jobs in order).
_PASS: HindsightPass | None = None


def _start(job: HindsightJob) -> tuple[int, str]:
    global _PASS
    _PASS = None   # the previous task's map goes first
    _PASS = HindsightPass(job)
    return _PASS.map.version, _PASS.detail


def _label(view: HindsightView) -> HindsightLabel:
    if _PASS is None:
        raise RuntimeError("no hindsight pass started in this worker")
    return _PASS.label(view)


def _end() -> None:
    # The pass's map copy, refinement and CRF scratch go, and the freed heap back to the kernel: without
    # the release the idle worker kept its peak (sample room, 320x240: 948 MB after a pass, 645 with it,
    # 633 warmed up; tests/unit/test_hindsight.py).
    global _PASS
    _PASS = None
    gc.collect()
    release_freed_memory()


def _init_worker(nice: int) -> None:
    # Ctrl-C reaches the whole process group: the node stops the worker itself (close()), which
    # otherwise printed a KeyboardInterrupt traceback into the node's log at every stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(nice)


def _ready() -> int:
    return os.getpid()


@dataclass
class RunningPass:
    """A pass handed to the worker: `started` gives (map version, refinement detail), then each of
    `labels` its view's HindsightLabel, in order, and `ended` is done when the worker has dropped the
    pass and given its memory back; each Future holds the exception if that step failed."""

    task_id: int
    started: Future
    labels: list[Future]
    ended: Future


class HindsightWorker:
    """One worker process that runs the passes in turn, each label its own call, so that the node can
    publish a task's labels as they come (the trainer's label_timeout counts to the first).

    Started with `spawn` (the node's process has DDS threads: forking it is unsafe) and warmed up at
    once, so the first task's end does not wait for its imports (0.6 GB resident, 0.34 GB of it its
    own, measured). `nice` lowers its CPU priority: the hindsight labels are for the trainer, which
    waits for a whole task anyway, while segmentation, mapping and the online labels are what must
    keep up with the camera.
    """

    def __init__(self, nice: int = 10) -> None:
        self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_init_worker, initargs=(nice,))
        self.ready: Future = self._pool.submit(_ready)   # the worker's pid once it is up

    def submit(self, job: HindsightJob) -> RunningPass:
        """Queue the job's pass (its views are sent one by one, as the worker gets to them)."""
        started = self._pool.submit(_start, replace(job, views=[]))
        labels = [self._pool.submit(_label, v) for v in job.views]
        return RunningPass(job.task_id, started, labels, self._pool.submit(_end))

    def close(self) -> None:
        """Stop the worker; a job still running is abandoned (its labels are lost, nothing else). When this
        returns, every Future of the worker's is done (failed with BrokenProcessPool, or cancelled)."""
        pid = self.ready.result() if self.ready.done() and self.ready.exception() is None else None
        # Only a live child of ours: a worker that died was reaped, and its pid may be another process's now.
        if pid is not None and any(p.pid == pid for p in multiprocessing.active_children()):
            try:   # a job still running would hold up this process's exit until it ends
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            # The pool sees its worker die and fails every Future it still holds. Shutting down first without
            # waiting left some of a pass's label Futures pending for over 30 s (once, in a full suite run beside
            # a demo): now the shutdown waits for the pool, at most 5 s, in case the worker does not die.
            stopper = threading.Thread(target=self._pool.shutdown, kwargs={"wait": True, "cancel_futures": True},
                                       daemon=True)
            stopper.start()
            stopper.join(5.0)
        else:
            self._pool.shutdown(wait=False, cancel_futures=True)
