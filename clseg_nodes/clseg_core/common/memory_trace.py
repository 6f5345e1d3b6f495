"""Python-side memory tracing for a soak: whether a node's RSS growth is memory that Python code holds
(objects and numpy arrays, which numpy reports to tracemalloc), and at which source lines.

Off unless the environment variable ``CLSEG_TRACE_MEMORY`` gives a period in seconds (`./clseg bench
soak --trace-memory NODE` sets it for one node). Then the node traces its allocations from the start
and, every period, compares a snapshot with its first one: the traced total and the source lines that
grew most are the run event ``memory_trace``. A step in RSS that the traced total does not follow lies
outside Python and numpy (C and C++ libraries: Open3D, rclpy, the DDS middleware, the allocator).
Tracing costs time on every Python allocation and a snapshot some hundred milliseconds; it is for
diagnosis, not for a run whose speed counts.

No ROS imports.
"""
from __future__ import annotations

import os
import tracemalloc
from typing import Any

from clseg_core.common.paths import ROOT

_ROOT = str(ROOT) + os.sep
ENV = "CLSEG_TRACE_MEMORY"
# Frames kept per allocation: enough to get from a library's line (numpy's `ones` is Python code) back
# to the clseg line that called it
FRAMES = 8


def period_from_env() -> float | None:
    """The tracing period [s] that ``CLSEG_TRACE_MEMORY`` asks for, or None (unset, empty or not > 0)."""
    value = os.environ.get(ENV, "").strip()
    if not value:
        return None
    try:
        period = float(value)
    except ValueError:
        raise ValueError(f"{ENV}={value!r}: expected a period in seconds (e.g. 60), or unset") from None
    return period if period > 0 else None


class MemoryTrace:
    """Traces this process's Python allocations from construction; `sample` compares with the first sample."""

    def __init__(self, top: int = 5) -> None:
        self.top = top
        self._first: tracemalloc.Snapshot | None = None
        if not tracemalloc.is_tracing():
            tracemalloc.start(FRAMES)

    def sample(self) -> dict[str, Any]:
        """{rss_mb (the process's own), traced_mb, peak_mb, growth: [{where, by, mb, diff_mb, count_diff}, ...]}
        with the `top` allocation sites whose traced memory grew most since the first sample (empty on the
        first): `where` the allocating line, `by` the innermost clseg line on its stack (None: none)."""
        current, peak = tracemalloc.get_traced_memory()
        rss = _rss_mb()
        snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
        growth: list[dict[str, Any]] = []
        if self._first is None:
            self._first = snap
        else:
            for st in snap.compare_to(self._first, "traceback")[: self.top]:
                frames = list(st.traceback)          # oldest first
                ours = [f for f in frames if _is_ours(f.filename)]
                growth.append({"where": _at(frames[-1]), "by": _at(ours[-1]) if ours else None,
                               "mb": round(st.size / 1e6, 3), "diff_mb": round(st.size_diff / 1e6, 3),
                               "count_diff": st.count_diff})
        return {"rss_mb": rss, "traced_mb": round(current / 1e6, 3), "peak_mb": round(peak / 1e6, 3),
                "growth": growth}


def _at(frame: tracemalloc.Frame) -> str:
    return f"{frame.filename}:{frame.lineno}"


def _is_ours(filename: str) -> bool:
    """A file of this checkout (its packages, benchmarks, tests), not of a library in its venv."""
    return filename.startswith(_ROOT) and "site-packages" not in filename


def _rss_mb() -> float | None:
    """This process's resident memory [MB] (Linux: /proc/self/statm), None where it cannot be read."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return round(pages * os.sysconf("SC_PAGE_SIZE") / 1e6, 3)
